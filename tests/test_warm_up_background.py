"""A compiled server is ready after one eager prediction; every graph it lists (``compile_batches``, the denoiser's
and the decoder's) is built after, in a thread of its own, while every call of a size without its graph runs eager
(issue 35: a first start of `make serve` in at most 30 s). torch.compile is replaced by a recorder here: what is
tested is which graph is built when and by which thread, not inductor."""
from __future__ import annotations

import json
import threading

import pytest
import torch

from polling import wait_for, wait_ready


class RecordingCompile:
    """Stands in for torch.compile: the "graph" is the function itself, and every call through it is recorded
    as (part, batch, thread name); a call of a part in ``gated`` waits for ``gate`` (a compile under way)."""

    def __init__(self, gated=(), fail=False):
        self.calls: list[tuple[str, int, str]] = []
        self.gate, self.gated, self.fail = threading.Event(), set(gated), fail
        self.waiting = threading.Event()

    def __call__(self, fn, **_):
        part = "decoder" if fn.__name__ == "decode" else "denoiser"

        def compiled(x, *args):
            self.calls.append((part, int(x.shape[0]), threading.current_thread().name))
            if self.fail:
                raise RuntimeError("no C++ compiler here")
            if part in self.gated:
                self.waiting.set()
                assert self.gate.wait(30), "the test never let the compile finish"
            return fn(x, *args)
        return compiled

    def built(self, thread_name=None) -> set:
        return {(part, n) for part, n, t in self.calls if thread_name is None or t == thread_name}


@pytest.fixture
def fake_compile(monkeypatch):
    import server.model_speed
    monkeypatch.setattr(server.model_speed, "prepare_cpu_compiler", lambda: None)   # no C++ builds here

    def install(**kw):
        recorder = RecordingCompile(**kw)
        monkeypatch.setattr(torch, "compile", recorder)
        return recorder
    return install


def test_a_warm_up_builds_the_parts_it_names_and_other_threads_stay_eager_until_built(fake_compile):
    from server.model_host import untrained_world_model
    rec = fake_compile(gated={"decoder"})
    wm = untrained_world_model().set_speed(compile=True)
    wm.warm_up((1,), only=True, parts=("denoiser",))
    assert rec.built() == {("denoiser", 1)} and wm.graph_batches() == {"denoiser": [1], "decoder": []}
    ctx, sampler = torch.zeros(1, 4, 4, 16, 16), wm.sampler("ddim", 2)
    z = wm.predict(ctx, torch.zeros(1, 3), 1, sampler, seed=0)
    eager = wm.decode(z)                                   # the decoder has no graph: eager, nothing built
    assert rec.built() == {("denoiser", 1)}
    worker = threading.Thread(target=wm.warm_up, args=((1,),), kwargs={"only": True, "parts": ("decoder",)},
                              name="warming")
    worker.start()
    try:
        assert rec.waiting.wait(30)                        # the other thread is building the decoder's graph...
        torch.testing.assert_close(wm.decode(z), eager)    # ...and this one's decode runs eager meanwhile
        assert ("decoder", 1) not in rec.built(threading.current_thread().name)
        assert wm.graph_batches()["decoder"] == []
    finally:
        rec.gate.set()
        worker.join(30)
    assert wm.graph_batches() == {"denoiser": [1], "decoder": [1]}
    wm.decode(z)                                           # built: this thread takes the graph now
    assert ("decoder", 1) in rec.built(threading.current_thread().name)
    wm.decode(torch.zeros(3, 4, 16, 16))                   # a size never warmed stays eager
    assert ("decoder", 3) not in rec.built()


def test_the_server_is_ready_before_any_graph_and_builds_them_after(tmp_path, fake_compile):
    from fastapi.testclient import TestClient

    from server.app import create_app
    from server.settings import Settings
    rec = fake_compile(gated={"denoiser"})
    app = create_app(Settings(untrained=True, compile=True, compile_batches=[1, 16], data_dir=str(tmp_path),
                              viser=False))
    both = ["denoiser", "decoder"]
    with TestClient(app) as c:
        try:
            ready = wait_ready(c)
            # ready with no graph built: the worker ran one eager prediction and built nothing
            assert ready["phase"] == "ready" and ready["warm_up_batches"] == [1] and ready["speeding_up"] == 2
            assert "compiling its graphs for batch 1, 16 in the background" in ready["message"]
            assert rec.built("nwm-model-worker") == set()
            speed = c.get("/api/models/current").json()["speed"]
            assert speed["compile"] and speed["graphs"] == {"denoiser": [], "decoder": []}
            assert speed["pending"] == [{"parts": both, "batch": 1}, {"parts": both, "batch": 16}]
            assert rec.waiting.wait(30)   # batch 1's graphs are being built after ready, in the background...
            speed = c.get("/api/models/current").json()["speed"]
            assert speed["building"] == {"parts": both, "batch": 1} and speed["graphs"]["denoiser"] == []
            body = {"world": {"family": "rooms", "seed": 3}, "start": c.get("/api/worlds/rooms/3/start").json(),
                    "actions": [[0.25, 0.0, 0.0], [0.25, 0.0, 0.1]], "settings": {"sampler": "ddim", "steps": 2},
                    "wait": True}
            r = c.post("/api/rollouts", json=body)   # ...while a rollout runs, eager
            assert r.status_code == 200, r.text
            assert rec.built("nwm-model-worker") == set()
        finally:
            rec.gate.set()
        engine = app.state.explorer.engine
        engine.speed.background.join(60)
        assert not engine.speed.background.is_alive()
        assert rec.built("nwm-warm-up-rest") == {("denoiser", 1), ("decoder", 1), ("denoiser", 16), ("decoder", 16)}
        speed = c.get("/api/models/current").json()["speed"]
        assert speed["graphs"] == {"denoiser": [1, 16], "decoder": [1, 16]} and speed["pending"] == []
        assert speed["building"] is None and set(speed["background_s"]) == {"denoiser+decoder@1", "denoiser+decoder@16"}
        ready = c.get("/api/ready").json()
        assert ready["speeding_up"] == 0 and ready["message"] == f"The model {ready['model']} is ready."
        c.post("/api/rollouts", json=body)   # built: the worker's calls take the graphs now
        assert ("denoiser", 1) in rec.built("nwm-model-worker")


def test_a_compile_that_fails_leaves_the_model_eager_and_the_card_says_so(tmp_path, fake_compile):
    from server.engine import Engine
    from server.settings import Settings
    fake_compile(fail=True)
    engine = Engine(Settings(untrained=True, compile=True, data_dir=str(tmp_path)))
    engine.load()                      # ready: the eager prediction does not touch the compiler
    engine.speed.background.join(60)
    speed = engine.card["speed"]
    assert "no C++ compiler" in speed["compile_error"] and speed["pending"] == []
    assert speed["graphs"] == {"denoiser": [], "decoder": []}   # every size stays eager
    assert engine.forward_ms > 0


def test_auto_precision_choices_are_kept_for_the_next_start(tmp_path, fake_compile, monkeypatch):
    from nwm.world_model import WorldModel
    from server.engine import Engine
    from server.model_speed import PRECISION_CHOICES
    from server.settings import Settings
    fake_compile()
    settings = Settings(untrained=True, compile=True, precision="auto", data_dir=str(tmp_path))
    first = Engine(settings)
    first.load()
    first.speed.background.join(60)
    chosen = first.wm.precision_choices()["bf16_by_batch_bucket"]
    assert "1" in chosen
    saved = json.loads((tmp_path / PRECISION_CHOICES).read_text())
    assert [entry["bf16_by_batch_bucket"] for entry in saved.values()] == [chosen]
    # the next start takes them without timing batch 1 again (a choice that flips compiles every graph anew)
    monkeypatch.setattr(WorldModel, "_bf16_measures_faster", lambda self, batch: pytest.fail("timed again"))
    second = Engine(settings)
    second.load()
    assert second.wm.precision_choices()["bf16_by_batch_bucket"] == chosen
    second.speed.background.join(60)


def test_remembered_choices_survive_a_broken_file(tmp_path):
    from nwm import precision
    path = tmp_path / "choices.json"
    assert precision.recall_choices(path, "k") == {}
    precision.remember_choices(path, "k", {1: True, 16: False})
    assert precision.recall_choices(path, "k") == {1: True, 16: False}
    assert precision.recall_choices(path, "other") == {}
    path.write_text("{not json")
    assert precision.recall_choices(path, "k") == {}
    precision.remember_choices(path, "k", {1: False})      # a broken file is replaced, not fatal
    assert precision.recall_choices(path, "k") == {1: False}
    assert precision.choices_key("a") != precision.choices_key("b")


@pytest.mark.browser
@pytest.mark.slow
def test_the_page_says_ready_while_speeding_up_and_then_ready(tmp_path, fake_compile):
    from chromium import launch, playwright_or_skip
    from polling import serve_on_loopback
    from server.app import create_app
    from server.settings import Settings
    sync_api = playwright_or_skip()
    rec = fake_compile(gated={"denoiser"})
    app = create_app(Settings(untrained=True, compile=True, data_dir=str(tmp_path), viser=False))
    try:
        with serve_on_loopback(app) as port, sync_api.sync_playwright() as p:
            browser = launch(p)
            page = browser.new_page(viewport={"width": 1366, "height": 768})
            page.goto(f"http://127.0.0.1:{port}/")
            badge = "document.getElementById('ready-badge')"
            page.wait_for_function(f"{badge}.textContent === 'ready · speeding up'", timeout=30_000)
            title = page.locator("#ready-badge").get_attribute("title")
            assert "compiling its graphs for batch 1, 2, 4 in the background" in title   # the default sizes
            assert not page.locator(".drive-keys button").first.is_disabled()   # usable meanwhile
            rec.gate.set()
            page.wait_for_function(f"{badge}.textContent === 'ready'", timeout=30_000)
            assert page.locator("#ready-badge").get_attribute("title").endswith("is ready.")
            browser.close()
    finally:
        rec.gate.set()
