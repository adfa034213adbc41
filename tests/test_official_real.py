"""The official model for real: `nwm serve --official PATH --sd-vae DIR` and `nwm eval --official` at 224x224 on
diffusers' AutoencoderKL built from stabilityai/sd-vae-ft-ema's config (random weights, saved with
``save_pretrained``) and a random CDiT-S/2 saved as the official train.py saves one (``ema`` and ``model`` with
``_orig_mod.`` prefixes, an ``argparse.Namespace``); no stand-in anywhere on the way. The SD-VAE is full size
(1.5 s to encode and 2.7 s to decode a frame on one fp32 thread here), so every request asks for the least that
still crosses each part: 2 denoising steps, time skip 8, a handful of candidates. Skipped only where the
`official` extra (diffusers) is not installed; `make install`, and so `.ci/run`, installs it."""
from __future__ import annotations

import argparse
import base64
import json

import cv2
import numpy as np
import pytest

pytest.importorskip("diffusers", reason="the official model's real path needs the `official` extra: "
                                        "pip install -e '.[official]' (make install brings it)")
pytest.importorskip("viser")
from fastapi.testclient import TestClient  # noqa: E402

from official_layout import NAME, write_official_dataset  # noqa: E402
from polling import wait_for  # noqa: E402
from server.engine import LIVE_STEP_S  # noqa: E402

pytestmark = pytest.mark.slow
MODEL = "CDiT-S/2"      # the smallest official size: 49.2 M parameters, 0.3 s a forward pass on one thread
FAST = {"sampler": "ddim", "steps": 2, "seed": 3}


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    from nwm.official import write_random_checkpoint, write_random_sd_vae
    root = tmp_path_factory.mktemp("official-real")
    vae = write_random_sd_vae(root / "sd-vae-ft-ema")
    ema = write_random_checkpoint(root / "0100000.pth.tar", MODEL)
    return {"root": root, "checkpoint": root / "0100000.pth.tar", "vae": vae, "ema": ema}


def serve_args(*flags):
    """`nwm serve`'s own parser over ``flags``."""
    from server.cli import add_serve_command
    parser = argparse.ArgumentParser()
    add_serve_command(parser.add_subparsers())
    return parser.parse_args(["serve", *flags])


@pytest.fixture(scope="module")
def client(files):
    """The explorer as `nwm serve --official ... --sd-vae ... --official-model CDiT-S/2` builds it (cmd_serve
    without the socket)."""
    from server.app import create_app
    from server.cli import build_settings
    from server.model_host import check_official
    settings = build_settings(serve_args("--official", str(files["checkpoint"]), "--sd-vae", str(files["vae"]),
                                         "--official-model", MODEL, "--data-dir", str(files["root"] / "ex"),
                                         "--no-viser"))
    check_official(settings)
    app = create_app(settings)
    with TestClient(app) as c:
        wait_for(lambda: c.get("/api/ready").status_code == 200, 300)
        c.app_state = app.state
        yield c


def png_shape(data: bytes) -> tuple:
    return cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR).shape


def test_the_card_names_the_official_model_on_the_sd_vae_with_its_ema_weights(client, files):
    import torch

    from nwm.models.autoencoder import SDVAE
    card = client.get("/api/models/current").json()
    assert card["source"] == "official" and card["name"] == "official-CDiT-S_2" and card["trained"]
    config = card["config"]
    assert (config["model"], config["autoencoder"], config["image_size"], config["latent_size"]) == \
        (MODEL, "SDVAE", 224, 28)
    assert config["cdit_params"] == 49_227_680          # the official CDiT-S/2's count at context 4, 28x28
    wm = client.app_state.explorer.engine.wm
    assert isinstance(wm.autoencoder, SDVAE) and type(wm.autoencoder.vae).__name__ == "AutoencoderKL"
    for key, value in wm.cdit.state_dict().items():     # the EMA weights, prefixes stripped (not `model`'s)
        assert torch.equal(value, files["ema"][key]), key


def test_rollout_rank_and_cem_run_on_224_frames(client):
    start = client.get("/api/worlds/rooms/3/start").json()
    r = client.post("/api/rollouts", json={"world": {"family": "rooms", "seed": 3}, "start": start,
                                           "actions": [[0.25, 0.0, 0.0]] * 2, "settings": FAST, "wait": True})
    assert r.status_code == 200, r.text
    res = r.json()["result"]
    assert res["model"] == "official-CDiT-S_2" and res["n_predictions"] == 2
    assert png_shape(client.get(res["images"]["pred"][0]).content) == (224, 224, 3)
    goal = {"x": start["x"] + 1.0 * np.cos(start["yaw"]), "y": start["y"] + 1.0 * np.sin(start["yaw"]),
            "yaw": start["yaw"]}
    planning = {"world": {"family": "rooms", "seed": 3}, "start": start, "goal": goal, "horizon": 8,
                "settings": {**FAST, "time_skip": 8}, "wait": True}
    rank = client.post("/api/planning/rank", json={**planning, "n": 3})
    assert rank.status_code == 200, rank.text
    ranked = rank.json()["result"]
    assert len(ranked["candidates"]) == 3 and all(c["energy"] is not None for c in ranked["candidates"])
    cem = client.post("/api/planning/cem", json={**planning, "n": 3, "topk": 2, "iterations": 1, "repeats": 1})
    assert cem.status_code == 200, cem.text
    assert len(cem.json()["result"]["plan"]["steps"]) == 8


def test_drive_steps_the_official_model(client):
    r = client.post("/api/drive/start", json={"workspace": "official-drive", "world": {"family": "rooms", "seed": 3},
                                              "settings": FAST})
    assert r.status_code == 200, r.text
    started = r.json()   # what it can deliver: a 224x224 decode through the SD-VAE is seconds on a CPU
    assert started["live"] == (started["step_estimate_s"] <= LIVE_STEP_S) and "a step with official-CDiT-S_2" in \
        started["note"]
    step = client.post("/api/drive/step", json={"workspace": "official-drive", "dx": 0.25}).json()
    assert step["t"] == 1 and step["latency_ms"] > 0
    assert png_shape(base64.b64decode(step["frame_png"])) == (224, 224, 3)
    assert 0.2 < step["compute_ms"] / 1000 / started["step_estimate_s"] < 5   # the estimate is of the right size


def test_nwm_eval_scores_it_on_an_official_layout_dataset(files, capsys):
    """`nwm eval --official` on a dataset as the official repository lays one out, its 4:3 frames through the
    official transform (centre crop to 4:3, squash to 224x224)."""
    from nwm.cli import main
    from nwm.official import VAE_WEIGHTS
    base = write_official_dataset(files["root"] / "data", n_trajectories=3, length=14, test=1)
    out = files["root"] / "eval"
    assert main(["eval", "--official", str(files["checkpoint"]), "--sd-vae", str(files["vae"]),
                 "--official-model", MODEL, "--data", str(base / "datasets" / NAME),
                 "--splits", str(base / "data_splits" / NAME), "--data-config", str(base / "config" / "data_config.yaml"),
                 "--dataset", NAME, "--n", "2", "--horizons", "1", "--n-rollouts", "0", "--official-sampler-n", "0",
                 "--sampler", "ddim", "--sampler-steps", "2", "--precision", "bf16", "--out", str(out)]) == 0
    scored = json.loads((out / "eval.json").read_text())
    weights = scored["provenance"]["weights"]
    assert weights["world_model"]["path"].endswith("0100000.pth.tar")
    assert set(weights["autoencoder"]["files"]) == {"config.json", VAE_WEIGHTS[0]}   # the SD-VAE folder, digested
    assert "wrote" in capsys.readouterr().out
