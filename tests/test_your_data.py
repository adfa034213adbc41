"""docs/your-data.md and the configs/custom_*.yaml templates, on a tiny dataset in the official layout written where
the page's relative paths point (datasets/mybot, data_splits/mybot, config/data_config.yaml)."""
import json
import re
import shlex
import shutil
from pathlib import Path

import pytest
import torch

from nwm.cli import main
from nwm.train.common import load_config, open_split
from nwm.train.config import parse_config
from official_layout import NAME, SPACING, write_official_dataset

REPO = Path(__file__).resolve().parents[1]
PAGE = REPO / "docs" / "your-data.md"
# What the page's training commands get added here, so that they run in seconds. The autoencoder and the world
# model keep their sizes: the page's main path fine-tunes the shipped ones, whose weights fix them.
TINY = {"autoencoder": [], "world-model": ["--set", "train.sample_every=2"], "policy": []}
EVAL_FAST = ["--n", "4", "--n-rollouts", "2", "--horizons", "1", "4", "--rollout-steps", "2", "--feedback", "latent"]
STEPS = ["--max-steps", "2", "--set", "train.batch_size=2", "--set", "train.val_every=2", "--set",
         "train.ckpt_every=2", "--set", "train.log_every=1"]


def page_blocks() -> list[list[str]]:
    """The commands of each ```bash block of the page (continuation lines joined, comments kept)."""
    blocks = re.findall(r"```bash\n(.*?)```", PAGE.read_text(), re.S)
    return [[line.strip() for line in block.replace("\\\n", " ").splitlines() if line.strip()] for block in blocks]


@pytest.fixture
def workdir(tmp_path, monkeypatch):
    """A folder laid out as the page's paths, with the repository's configs/, as the working folder."""
    write_official_dataset(tmp_path)
    shutil.copytree(REPO / "configs", tmp_path / "configs")
    monkeypatch.chdir(tmp_path)
    return tmp_path


@pytest.mark.parametrize("template, schema", [
    ("custom_autoencoder.yaml", "nwm.train.autoencoder.AutoencoderConfig"),
    ("custom_world_model.yaml", "nwm.train.world_model.WorldModelConfig"),
    ("custom_nomad.yaml", "nwm.train.policy.PolicyConfig"),
])
def test_templates_parse_and_find_the_official_layout_dataset(workdir, template, schema):
    import importlib
    module, name = schema.rsplit(".", 1)
    config = parse_config(load_config(Path("configs") / template), getattr(importlib.import_module(module), name))
    assert (config.data.root, config.data.splits, config.data.dataset_name, config.data.data_config) == \
        (f"datasets/{NAME}", f"data_splits/{NAME}", NAME, "config/data_config.yaml")
    train, test = (open_split(config.data, split, preload=False) for split in ("train", "test"))
    assert (len(train.names), len(test.names), train.spacing, train.frames.transform) == (4, 2, SPACING, "official")


def serve_in_process(args: list[str]):
    """What `nwm serve ARGS` would host, as an app in this process (the page's last step must not block)."""
    import argparse

    from fastapi.testclient import TestClient
    from server.app import create_app
    from server.cli import add_serve_command, build_settings
    parser = argparse.ArgumentParser()
    add_serve_command(parser.add_subparsers(dest="command"))
    settings = build_settings(parser.parse_args(args)).model_copy(update={"viser": False, "compile": False})
    return TestClient(create_app(settings))


@pytest.mark.slow
def test_every_command_of_the_page_runs(workdir):
    shutil.rmtree(workdir / "data_splits")  # step 1 makes them
    ran, served = [], None
    for block in page_blocks():
        for line in block:
            if line.startswith("#"):
                continue
            args = shlex.split(line)
            assert args[0] == "nwm", f"the page's bash blocks hold nwm commands only: {line}"
            if args[1] == "serve":
                served = serve_in_process(args[1:])
                ran.append("serve")
                continue
            if args[1] == "train" and args[2] != "plot":
                args += TINY[args[2]] + STEPS
            if args[1] == "eval":
                args += EVAL_FAST
            assert main(args[1:]) == 0, f"failed: {' '.join(args)}"
            ran.append(" ".join(args[1:3]))
    assert ran == ["data splits", "data check", "train autoencoder", "train world-model", "train plot",
                   "train policy", "eval --checkpoint", "serve"]
    assert (workdir / "runs" / "mybot-wm" / "loss.png").is_file()
    # the main path fine-tunes the shipped model: 2 steps in its warm-up leave its weights all but as shipped
    from nwm.checkpoints import load_checkpoint, model_state_dict, weights_file
    tuned = load_checkpoint(workdir / "runs" / "mybot-wm" / "checkpoints" / "latest.pt")
    assert tuned["config"]["train_config"]["from_checkpoint"] == "shipped:embedded-ti/world_model"
    shipped = model_state_dict(load_checkpoint(weights_file("shipped:embedded-ti/world_model")), use_ema=True)
    for key in ("x_embedder.proj.weight", "final_layer.linear.weight"):
        assert torch.allclose(tuned["ema"][key].float(), shipped[key].float(), atol=1e-3), key
    assert (workdir / "runs" / "mybot-nomad" / "checkpoints" / "latest.pt").is_file()
    scored = json.loads((workdir / "runs" / "mybot-eval" / "eval.json").read_text())
    assert scored["one_shot"]["k4"]["n"] > 0 and "copy_psnr" in scored["one_shot"]["k4"]
    with served as client:  # the official layout served as it lies: its splits, its section's spacing
        info = client.get("/api/datasets/mybot").json()
        written = {split: len((workdir / "data_splits" / NAME / split / "traj_names.txt").read_text().split())
                   for split in ("train", "test")}  # as step 1 drew them
        assert info["splits"] == written and min(written.values()) > 0
        assert info["metric_waypoint_spacing"] == SPACING


def test_a_shipped_reference_names_what_is_shipped():
    from nwm.checkpoints import CheckpointError, weights_file
    assert weights_file("shipped:embedded-ti/autoencoder").is_file() and weights_file("runs/x.pt") == Path("runs/x.pt")
    with pytest.raises(CheckpointError, match="has no component 'decoder'; it has autoencoder, world_model"):
        weights_file("shipped:embedded-ti/decoder")
    with pytest.raises(CheckpointError, match="No shipped model named 'nope'"):
        weights_file("shipped:nope/world_model")
