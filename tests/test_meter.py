"""The hallucination meter (issue 40): its statistics, its choice on a validation world, the explorer's reading of
a rollout against a calibration, and the API: meter on by default where there is no truth, the overlay, bounds."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch
from fastapi.testclient import TestClient

from nwm.evaluation import meter
from polling import wait_ready


def test_auroc_and_spearman_match_their_definitions():
    rng = np.random.default_rng(0)
    score = rng.normal(size=200)
    positive = score + rng.normal(size=200) > 0.5
    pairs = [(p, n) for p in score[positive] for n in score[~positive]]
    brute = np.mean([(p > n) + 0.5 * (p == n) for p, n in pairs])
    assert meter.auroc(score, positive) == pytest.approx(brute)
    assert meter.auroc(np.ones(10), np.arange(10) < 3) == pytest.approx(0.5)      # ties: chance
    assert meter.spearman(np.arange(20.0), np.arange(20.0) ** 3) == pytest.approx(1.0)
    assert meter.spearman(np.arange(20.0), -np.arange(20.0)) == pytest.approx(-1.0)
    ci = meter.bootstrap(meter.spearman, score, score + rng.normal(size=200), n=200)
    assert ci["lo"] <= ci["value"] <= ci["hi"] and ci["value"] > 0.5


def test_spreads_grow_with_the_samples_disagreement():
    base = torch.zeros(8, 2, 4, 8, 8)
    noise = torch.randn(8, 2, 4, 8, 8)
    latents = base + noise * torch.tensor([0.1, 2.0]).view(1, 2, 1, 1, 1)   # frame 1 disagrees 20x more
    levels = (128 + noise[:, :, :3].repeat_interleave(4, -1).repeat_interleave(4, -2)
              * torch.tensor([1.0, 20.0]).view(1, 2, 1, 1, 1))
    for s in (2, 4, 8):
        spreads = meter.frame_spreads(latents, levels, s)
        for kind in meter.SPREADS:
            assert spreads[kind].shape == (2,) and spreads[kind][1] > 5 * spreads[kind][0], (s, kind)
        assert spreads["map"].shape == (2, 32, 32)
    same = meter.frame_spreads(latents, levels.expand(8, -1, -1, -1, -1).clone()[:1].expand(8, -1, -1, -1, -1), 4)
    assert torch.all(same["pixel_std"] == 0)   # identical samples: no spread


def synthetic_book(samples=(2, 4, 8), n=400, seed=0) -> meter.FrameBook:
    """Frames whose error follows a hidden difficulty; S samples see it through noise that shrinks with S."""
    rng = np.random.default_rng(seed)
    book = meter.FrameBook(samples)
    difficulty = rng.gamma(2.0, 5.0, n)
    book.rmse = list(difficulty + rng.normal(0, 1, n))
    book.psnr = list(20 * np.log10(255 / np.maximum(book.rmse, 1)))
    book.horizon = list(rng.integers(1, 9, n))
    for s in samples:
        for kind in meter.SPREADS:
            book.spread[(s, kind)] = list(difficulty + rng.normal(0, 8 / s, n))
        book.within[s] = list(rng.uniform(0.3, 0.7, n))
    return book


def test_choose_takes_the_fewest_samples_within_the_best_ones_interval_and_scores_another_world():
    book = synthetic_book()
    record = {p: {"_book": book, "by_samples": {str(s): {k: meter.calibration(*book.arrays(s, k), book.within[s],
                                                                                 book.horizon, seed=1)
                                                         for k in meter.SPREADS} for s in book.samples}}
              for p in meter.PROTOCOLS}
    best = max(record["rollouts"]["by_samples"]["8"][k]["auroc_worst_quarter"]["value"] for k in meter.SPREADS)
    chosen = meter.choose(record)
    table = record["rollouts"]["by_samples"]
    assert chosen["best"]["auroc"] == pytest.approx(max(table[s][k]["auroc_worst_quarter"]["value"]
                                                        for s in table for k in table[s]))
    floor = table[str(chosen["best"]["samples"])][chosen["best"]["spread"]]["auroc_worst_quarter"]["lo"]
    assert table[str(chosen["samples"])][chosen["spread"]]["auroc_worst_quarter"]["value"] >= floor
    assert all(table[str(s)][chosen["spread"]]["auroc_worst_quarter"]["value"] < floor
               for s in book.samples if s < chosen["samples"])
    assert best > 0.8 and len(chosen["expected_psnr"]) == len(chosen["edges"]) - 1
    assert np.all(np.diff(chosen["spread_means"]) > 0)                   # deciles, in order
    assert chosen["flag_on_validation"]["recall"] > 0.6
    # another world of the same kind: the validation curve predicts its bins within a dB or two
    other = synthetic_book(seed=5)
    other_record = {p: {"_book": other, "by_samples": record[p]["by_samples"]} for p in meter.PROTOCOLS}
    scored = meter.score_against(other_record, chosen)["rollouts"]
    assert scored["against_validation_curve"]["mean_abs_gap_db"] < 2.0
    assert scored["flag_validation_worst"]["threshold"] == chosen["threshold"]


def calibration_file(tmp_path, model="untrained-tiny", samples=4):
    path = tmp_path / "meter.json"
    path.write_text(json.dumps({"model": model, "samples": samples, "spread": "pixel_std", "threshold": 10.0,
                                "worst_rmse": 30.0, "edges": [0, 5, 10, 20], "spread_means": [2.0, 7.0, 15.0],
                                "expected_psnr": [30.0, 24.0, 16.0], "expected_rmse": [8, 16, 40],
                                "calibrated_on": "the validation world (test)", "record": "meter.json",
                                "sampler": "ddim2"}))
    return path


def test_a_reading_follows_the_calibration_curve_and_says_when_it_cannot(tmp_path):
    from server.meter import UNCALIBRATED, Calibration, read
    calibration = Calibration.read(calibration_file(tmp_path))
    rng = np.random.default_rng(0)
    quiet = np.full((4, 1, 16, 16, 3), 128, np.uint8) + rng.integers(0, 2, (4, 1, 16, 16, 3)).astype(np.uint8)
    loud = rng.integers(0, 255, (4, 1, 16, 16, 3)).astype(np.uint8)
    pred = np.concatenate([quiet, loud], 1)                                 # frame 0 agrees, frame 1 does not
    latents = torch.zeros(4, 2, 4, 4, 4)
    reading = read(pred, latents, calibration)
    assert reading.spread[0] < 1 < 10 < reading.spread[1]
    assert reading.expected_psnr[0] == pytest.approx(30.0) and reading.expected_psnr[1] == pytest.approx(16.0)
    assert reading.flagged == [1] and reading.calibrated_on == "the validation world (test)"
    assert "calibrated for 4 samples, this rollout has 2" in read(pred[:2], latents[:2], calibration).note
    assert "approximate" in read(pred, latents, calibration, sampler="ddpm250").note   # calibrated at another
    assert read(pred, latents, calibration, sampler="").note is None
    bare = read(pred, latents, None)
    assert bare.note == UNCALIBRATED and bare.expected_psnr is None and bare.flagged == []
    assert calibration.expected(np.array([4.5]))[0] == pytest.approx(27.0)   # linear between bins


@pytest.fixture
def calibrated(tmp_path, monkeypatch):
    """The untrained model with a calibration (the shipped one's file is read the same way)."""
    import server.meter
    calibration = server.meter.Calibration.read(calibration_file(tmp_path))
    monkeypatch.setattr(server.meter, "calibration_for", lambda name: calibration if name == "untrained-tiny" else None)
    return calibration


def test_a_rollout_with_samples_carries_the_meter_and_its_overlay(tmp_path, calibrated):
    from server.app import create_app
    from server.settings import Settings
    app = create_app(Settings(untrained=True, data_dir=str(tmp_path), default_sampler_steps=2, viser=False))
    with TestClient(app) as c:
        wait_ready(c)
        assert c.get("/api/models/current").json()["meter"]["samples"] == 4
        body = {"world": {"family": "rooms", "seed": 3}, "start": c.get("/api/worlds/rooms/3/start").json(),
                "actions": [[0.25, 0.0, 0.0]] * 3, "settings": {"sampler": "ddim", "steps": 2, "samples": 4, "seed": 1},
                "wait": True}
        res = c.post("/api/rollouts", json=body).json()["result"]
        m = res["meter"]
        assert m["samples"] == 4 and len(m["spread"]) == len(m["expected_psnr"]) == 3
        assert m["calibrated_on"] == "the validation world (test)"
        assert m["flagged"] == [i for i, s in enumerate(m["spread"]) if s >= 10.0]
        assert np.allclose(m["expected_psnr"], calibrated.expected(np.array(m["spread"])), atol=0.01)
        png = c.get(f"/api/rollouts/{res['id']}/images/overlay/0.png")
        assert png.status_code == 200 and png.content[:4] == b"\x89PNG"
        one = c.post("/api/rollouts", json={**body, "settings": {**body["settings"], "samples": 1}}).json()["result"]
        assert one["meter"] is None and "overlay" not in one["images"]
        assert c.get(f"/api/rollouts/{one['id']}/images/overlay/0.png").status_code == 404
        too_many = c.post("/api/rollouts", json={**body, "settings": {**body["settings"], "samples": 10_000}})
        assert too_many.status_code == 422


def test_the_meter_turns_on_where_there_is_no_truth(tmp_path, calibrated):
    import cv2
    from server.app import create_app
    from server.settings import Settings
    app = create_app(Settings(untrained=True, data_dir=str(tmp_path), default_sampler_steps=2, viser=False))
    with TestClient(app) as c:
        wait_ready(c)
        wid = c.post("/api/workspaces").json()["id"]
        assert c.get(f"/api/workspaces/{wid}").json()["settings"]["samples"] == 1   # a map: truth, no meter
        ok, png = cv2.imencode(".png", np.full((64, 64, 3), 90, np.uint8))
        up = c.post("/api/uploads", content=png.tobytes(), headers={"content-type": "image/png"}).json()
        c.patch(f"/api/workspaces/{wid}", json={"upload_id": up["upload_id"], "use_upload": True})
        assert c.get(f"/api/workspaces/{wid}").json()["settings"]["samples"] == calibrated.samples
        c.patch(f"/api/workspaces/{wid}", json={"settings": {"samples": 2}})   # a person's own choice stays
        c.patch(f"/api/workspaces/{wid}", json={"use_upload": True})
        assert c.get(f"/api/workspaces/{wid}").json()["settings"]["samples"] == 2
