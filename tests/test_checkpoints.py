"""Safe loading, the official layout, strict key reports, atomic saves."""
import argparse
import os
import pickle

import pytest
import torch

from nwm.checkpoints import (CheckpointError, load_checkpoint, load_into, model_state_dict, save_checkpoint,
                             validate_name)
from nwm.models.cdit import CDiT_models


def _small():
    return CDiT_models["CDiT-Ti/2"](context_size=2, input_size=8)


def test_official_layout_round_trips_with_prefixes(tmp_path):
    model = _small()
    sd = model.state_dict()
    official = {"model": {f"_orig_mod.{k}": v for k, v in sd.items()}, "ema": {f"module.{k}": v for k, v in sd.items()},
                "opt": {}, "args": argparse.Namespace(model="CDiT-Ti/2", lr=8e-5), "epoch": 3, "train_steps": 100}
    path = tmp_path / "0000100.pth.tar"
    torch.save(official, path)
    ckpt = load_checkpoint(path)
    assert ckpt["args"].lr == 8e-5 and ckpt["train_steps"] == 100
    other = _small()
    load_into(other, model_state_dict(ckpt, use_ema=True))
    for k, v in other.state_dict().items():
        assert torch.equal(v, sd[k])
    save_checkpoint(tmp_path / "ours.pt", model=sd, ema=sd, config={"model": "CDiT-Ti/2"}, train_steps=5,
                    args=argparse.Namespace(a=1))
    again = load_checkpoint(tmp_path / "ours.pt")
    assert again["config"] == {"model": "CDiT-Ti/2"} and again["train_steps"] == 5
    assert set(again["ema"]) == set(sd)


class _Payload:
    def __reduce__(self):
        return (os.system, ("touch /tmp/nwm_pwned_by_checkpoint",))


def test_pickle_with_arbitrary_object_is_refused_before_running(tmp_path):
    marker = "/tmp/nwm_pwned_by_checkpoint"
    if os.path.exists(marker):
        os.unlink(marker)
    path = tmp_path / "evil.pth.tar"
    torch.save({"model": {}, "payload": _Payload()}, path)
    with pytest.raises(CheckpointError, match="Refusing"):
        load_checkpoint(path)
    assert not os.path.exists(marker)
    raw = tmp_path / "raw.pkl"
    raw.write_bytes(pickle.dumps(_Payload()))
    with pytest.raises(CheckpointError):
        load_checkpoint(raw)
    assert not os.path.exists(marker)


def test_corrupt_truncated_and_missing_files_give_clear_errors(tmp_path):
    model = _small()
    good = tmp_path / "good.pt"
    save_checkpoint(good, model=model.state_dict())
    truncated = tmp_path / "truncated.pt"
    truncated.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    with pytest.raises(CheckpointError, match="truncated or corrupt"):
        load_checkpoint(truncated)
    with pytest.raises(CheckpointError, match="No checkpoint file"):
        load_checkpoint(tmp_path / "absent.pt")
    for i, junk in enumerate([b"", b"not a checkpoint", bytes(range(256)) * 4, b"PK\x03\x04" + b"\x00" * 64]):
        path = tmp_path / f"junk{i}.pt"
        path.write_bytes(junk)
        with pytest.raises(CheckpointError, match="not a readable PyTorch checkpoint"):
            load_checkpoint(path)


def test_mismatched_state_dict_report_names_the_keys():
    sd = _small().state_dict()
    sd.pop("pos_embed")
    sd["extra.weight"] = torch.zeros(1)
    sd["x_embedder.proj.bias"] = torch.zeros(7)
    with pytest.raises(CheckpointError) as err:
        load_into(_small(), sd)
    text = str(err.value)
    assert "1 missing" in text and "pos_embed" in text
    assert "1 unexpected" in text and "extra.weight" in text
    assert "wrong shape" in text and "x_embedder.proj.bias" in text


def test_save_is_atomic_when_interrupted(tmp_path, monkeypatch):
    path = tmp_path / "latest.pt"
    save_checkpoint(path, model={"w": torch.ones(2)}, train_steps=1)

    def boom(*args, **kwargs):
        raise OSError("disk full")
    monkeypatch.setattr(torch, "save", boom)
    with pytest.raises(OSError):
        save_checkpoint(path, model={"w": torch.zeros(2)}, train_steps=2)
    assert load_checkpoint(path)["train_steps"] == 1  # the old file survives whole
    assert [p.name for p in tmp_path.iterdir()] == ["latest.pt"]  # no temp file left


@pytest.mark.parametrize("bad", ["../etc/passwd", "a/b", "", ".hidden", "x" * 100])
def test_names_are_ids_not_paths(bad):
    with pytest.raises(CheckpointError):
        validate_name(bad)
