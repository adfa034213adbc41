"""Errors in training are sentences (issue 37): `nwm train world-model` on the page's template with what a user gets
wrong: the autoencoder run renamed (checked before the run starts, naming the runs that do exist), a key missing
from the config, a frame missing from a trajectory. Each ends with exit status 2 and one line on stderr."""
from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from nwm.cli import main

TEMPLATE = Path(__file__).resolve().parents[1] / "configs" / "custom_world_model.yaml"


@pytest.fixture
def user(tmp_path, monkeypatch):
    """A user's folder: a tiny world, an autoencoder run (runs/mybot-ae) and the template filled in for them."""
    from nwm.checkpoints import save_checkpoint
    from nwm.models.autoencoder import TinyAutoencoder
    monkeypatch.chdir(tmp_path)
    assert main(["world", "make", "--out", "tw", "--families", "maze", "--maps", "1", "--test-maps", "1",
                 "--trajectories", "2", "--steps", "24", "--size", "64", "--supersample", "1", "--no-progress"]) == 0
    ae = TinyAutoencoder(64)
    Path("runs/mybot-ae/checkpoints").mkdir(parents=True)
    save_checkpoint("runs/mybot-ae/checkpoints/latest.pt", model=ae.state_dict(), config={"autoencoder": ae.config()})
    config = yaml.safe_load(TEMPLATE.read_text())
    config["data"].update(root="tw", splits="tw/splits", data_config="tw/data_config.yaml", dataset_name=None)
    return config


def train_with(config: dict, capsys) -> str:
    """`nwm train world-model` on ``config`` written to wm.yaml: exit 2 and the one line it ended with (progress
    bars may come before it), no traceback."""
    Path("wm.yaml").write_text(yaml.safe_dump(config))
    assert main(["train", "world-model", "wm.yaml", "--max-steps", "1"]) == 2
    err = capsys.readouterr().err.strip()
    assert "Traceback" not in err, err
    return err.splitlines()[-1]


def test_a_renamed_autoencoder_run_is_named_before_the_run_starts(user, capsys):
    user["autoencoder"] = "runs/mybot-ae-v2/checkpoints/latest.pt"   # the user renamed the autoencoder's run_name
    err = train_with(user, capsys)
    assert err.startswith("nwm train: wm.yaml: `autoencoder: runs/mybot-ae-v2/checkpoints/latest.pt` names no "
                          "checkpoint") and "runs/mybot-ae/checkpoints/latest.pt" in err
    assert not Path("runs/mybot-wm").exists()                         # nothing started


def test_a_missing_key_is_a_sentence(user, capsys):
    del user["train"]["lr"]
    assert train_with(user, capsys) == "nwm train: wm.yaml: missing key train.lr"


def test_a_missing_frame_names_the_frame_and_the_check(user, capsys):
    frame = next(Path("tw").glob("maze_0000000_t000/7.jpg"))
    frame.unlink()
    err = train_with(user, capsys)
    assert f"missing or unreadable frame {frame}" in err and "`nwm data check tw` lists" in err
