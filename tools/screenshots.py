"""The docs' screenshots (docs/screenshots/*.png, shown by README.md, docs/explorer.md and docs/planning.md): the
browser test's tour of the explorer (tests/explorer_tour.py, checks included) in headless Debian Chromium, on
an untrained model, so the imagined frames are noise. The tests keep their screenshots in temporary folders:
this is the one thing that writes these files.

    .venv/bin/python tools/screenshots.py --out docs/screenshots          # make screenshots (a few minutes)
"""
from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT), str(ROOT / "tests")]

from chromium import launch, untrained_explorer  # noqa: E402  (the browser tests' launcher and server)
from explorer_tour import open_page, run_tour  # noqa: E402


def take_screenshots(out: Path) -> list[Path]:
    """The tour's screenshots, written under ``out``; their paths."""
    from playwright.sync_api import sync_playwright
    with tempfile.TemporaryDirectory(prefix="nwm-screenshots-") as data, untrained_explorer(data) as (base, app), \
            sync_playwright() as p:
        browser = launch(p)
        try:
            return run_tour(open_page(browser), base, app, out).saved
        finally:
            browser.close()


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=ROOT / "docs" / "screenshots", help="folder for the PNGs")
    args = parser.parse_args(argv)
    for path in take_screenshots(args.out):
        print(path)


if __name__ == "__main__":
    main()
