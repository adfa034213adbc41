"""What the real-browser tests share: Debian's /usr/bin/chromium driven by Playwright (never `playwright install`),
and the explorer on an untrained model served on loopback for it."""
import contextlib
from pathlib import Path

import pytest

from polling import serve_on_loopback

CHROMIUM = "/usr/bin/chromium"
LAUNCH_ARGS = ["--no-sandbox", "--disable-gpu", "--enable-unsafe-swiftshader", "--disable-dev-shm-usage",
               "--no-first-run", "--disable-background-networking", "--disable-component-update", "--disable-sync"]


def playwright_or_skip():
    """Playwright's sync API, or skip the calling test module saying what is missing."""
    if not Path(CHROMIUM).exists():
        pytest.skip(f"{CHROMIUM} is absent: apt-get install -y chromium (Debian's package; no browser download)",
                    allow_module_level=True)
    pytest.importorskip("viser")
    return pytest.importorskip("playwright.sync_api", reason="playwright is not installed (pip install playwright)")


def launch(playwright):
    """Headless chromium in software WebGL (no GPU here)."""
    return playwright.chromium.launch(executable_path=CHROMIUM, headless=True, args=LAUNCH_ARGS)


@contextlib.contextmanager
def untrained_explorer(data_dir):
    """(the base URL, the app) of the explorer on a random-weights model, two-step sampler, once it is ready."""
    from server.app import create_app
    from server.settings import Settings
    app = create_app(Settings(untrained=True, data_dir=str(data_dir), default_sampler_steps=2))
    with serve_on_loopback(app) as port:
        yield f"http://127.0.0.1:{port}", app
