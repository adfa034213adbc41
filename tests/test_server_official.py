"""Official checkpoints in the explorer's plumbing: `nwm serve --official PATH --sd-vae DIR` on a tiny synthetic file
in the official layout (argparse.Namespace args, `ema` and `model`, `_orig_mod.` prefixes) with a stand-in for the
SD-VAE at 64x64, so that it runs in seconds and without diffusers: the model card, the checkpoint switcher and an A/B
of two checkpoints. The real path (diffusers' AutoencoderKL at 224x224) is tests/test_official_real.py; the refusals
of bad input are tests/test_official_checks.py."""
from __future__ import annotations

import argparse
import json
import time

import pytest
import torch
import torch.nn.functional as F

pytest.importorskip("viser")
from fastapi.testclient import TestClient  # noqa: E402

from server.app import create_app  # noqa: E402
from server.settings import Settings  # noqa: E402


class FakeSDVAE(torch.nn.Module):
    """The SD-VAE's interface (encode/decode/scale_factor/downsample/latent_channels/image_size) at 64 -> 16."""
    downsample = 4
    latent_channels = 4
    scale_factor = 0.18215
    image_size = 64

    def encode(self, images, generator=None):
        z = F.avg_pool2d(images, self.downsample)
        return torch.cat([z, z.mean(1, keepdim=True)], 1) * self.scale_factor

    def decode(self, latents):
        x = F.interpolate(latents[:, :3] / self.scale_factor, scale_factor=self.downsample, mode="nearest")
        return x.clamp(-1, 1)


def official_file(path, seed_model=1, seed_ema=2):
    from nwm.models.cdit import CDiT_models
    torch.manual_seed(seed_model)
    model = CDiT_models["CDiT-Ti/2"](context_size=4, input_size=16).state_dict()
    torch.manual_seed(seed_ema)
    ema = CDiT_models["CDiT-Ti/2"](context_size=4, input_size=16).state_dict()
    ckpt = {"model": {"_orig_mod." + k: v for k, v in model.items()},
            "ema": {"_orig_mod." + k: v for k, v in ema.items()},
            "opt": {}, "args": argparse.Namespace(model="CDiT-Ti/2", context_size=4, image_size=64, lr=1e-4),
            "epoch": 3, "train_steps": 1234}
    torch.save(ckpt, path)
    return ema


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    root = tmp_path_factory.mktemp("official")
    ckpt = root / "0100000.pth.tar"
    ema = official_file(ckpt)
    vae = root / "sd-vae-ft-ema"
    vae.mkdir()
    (vae / "config.json").write_text(json.dumps({"_class_name": "AutoencoderKL"}))
    (vae / "diffusion_pytorch_model.safetensors").write_bytes(b"")   # never read: the stand-in replaces the VAE
    return ckpt, vae, ema, root


@pytest.fixture(scope="module")
def client(files):
    import server.model_host as mh
    ckpt, vae, _, root = files
    orig = mh.make_sd_vae
    mh.make_sd_vae = lambda path: FakeSDVAE()      # only while the model loads (in the worker)
    app = create_app(Settings(official=str(ckpt), sd_vae=str(vae), official_model="CDiT-Ti/2",
                              data_dir=str(root / "ex"), default_sampler_steps=2, viser=False))
    with TestClient(app) as c:
        try:
            end = time.time() + 60
            while c.get("/api/ready").status_code != 200:
                assert time.time() < end, c.get("/api/ready").json()
                time.sleep(0.05)
        finally:
            mh.make_sd_vae = orig
        c.app_state = app.state
        yield c


def test_official_checkpoint_loads_with_ema_weights(client, files):
    _, _, ema, _ = files
    card = client.get("/api/models/current").json()
    assert card["source"] == "official" and card["name"] == "official-CDiT-Ti_2" and card["trained"]
    assert card["config"]["latent_size"] == 16 and card["config"]["image_size"] == 64
    wm = client.app_state.explorer.engine.wm
    for k, v in wm.cdit.state_dict().items():
        assert torch.equal(v, ema[k]), k                     # the EMA weights, prefixes stripped
    start = client.get("/api/worlds/rooms/3/start").json()
    r = client.post("/api/rollouts", json={"world": {"family": "rooms", "seed": 3}, "start": start,
                                           "actions": [[0.25, 0.0, 0.0]] * 2, "settings": {"steps": 2, "seed": 1},
                                           "wait": True})
    assert r.status_code == 200 and r.json()["result"]["model"] == "official-CDiT-Ti_2"


def test_switcher_card_and_ab_of_two_checkpoints(client):
    models = {m["name"]: m for m in client.get("/api/models").json()["models"]}
    assert models["official-CDiT-Ti_2"]["loaded"] and "untrained-tiny" in models
    assert client.get("/api/models/untrained-tiny/card").json()["trained"] is False
    assert client.get("/api/models/official-CDiT-Ti_2/card").json()["source"] == "official"
    assert client.get("/api/models/nope/card").status_code == 404
    start = client.get("/api/worlds/rooms/3/start").json()
    r = client.post("/api/ab", json={"world": {"family": "rooms", "seed": 3}, "start": start,
                                     "actions": [[0.25, 0.0, 0.0]] * 2, "a": {"settings": {"steps": 2}},
                                     "b": {"model": "untrained-tiny", "settings": {"steps": 2}}, "wait": True})
    assert r.status_code == 200, r.text
    ab = r.json()["result"]
    assert ab["a"]["model"] == "official-CDiT-Ti_2" and ab["b"]["model"] == "untrained-tiny"
    assert ab["a"]["rollout"]["frames_sha256"] != ab["b"]["rollout"]["frames_sha256"]
    assert client.post("/api/models/select", json={"name": "untrained-tiny"}).json()["name"] == "untrained-tiny"
    names = {m["name"] for m in client.get("/api/models").json()["models"]}
    assert "official-CDiT-Ti_2" in names                    # kept: it can be switched back to
    assert client.post("/api/models/select", json={"name": "official-CDiT-Ti_2"}).json()["source"] == "official"
