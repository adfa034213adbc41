"""Bad input to `nwm serve --official` and `nwm eval --official`: a checkpoint of another size than
--official-model, an SD-VAE folder without weights, files that are not official checkpoints, diffusers missing.
Each is refused with one line that names the file and the fix, before anything starts (no server, no eval). The
checks read no weights (the checkpoint memory-mapped, the VAE folder listed), so these files need not be real."""
from __future__ import annotations

import json
import pickle

import pytest
import torch

pytest.importorskip("viser")
from nwm.cli import main  # noqa: E402
from nwm.official import VAE_WEIGHTS, write_random_checkpoint  # noqa: E402

SMALL = "CDiT-Ti/2"   # the official layout at a size that saves in a second


@pytest.fixture(scope="module")
def good(tmp_path_factory):
    """A checkpoint in the official train.py layout and an SD-VAE folder that pass every check."""
    root = tmp_path_factory.mktemp("official-checks")
    checkpoint = root / "0100000.pth.tar"
    write_random_checkpoint(checkpoint, SMALL)
    vae = root / "sd-vae-ft-ema"
    vae.mkdir()
    (vae / "config.json").write_text(json.dumps({"_class_name": "AutoencoderKL"}))
    (vae / VAE_WEIGHTS[0]).write_bytes(b"")
    return checkpoint, vae


@pytest.fixture
def nothing_starts(monkeypatch):
    """Fails the test if `nwm serve` gets as far as building the app."""
    import server.app
    def refuse(*args, **kwargs):
        raise AssertionError("the server was started despite bad input")
    monkeypatch.setattr(server.app, "create_app", refuse)


def refused(capsys, argv, *words) -> str:
    """Run ``nwm argv``: exit status 2 and one line on stderr that holds every one of ``words``."""
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "Traceback" not in err, err
    for word in words:
        assert str(word) in err, (word, err)
    return err


def serve(checkpoint, vae, tmp_path, *more):
    return ["serve", "--official", str(checkpoint), "--sd-vae", str(vae), "--data-dir", str(tmp_path), *more]


def evaluate(checkpoint, vae, tmp_path, *more):
    return ["eval", "--official", str(checkpoint), "--sd-vae", str(vae), "--data", str(tmp_path / "none"),
            "--out", str(tmp_path / "eval"), *more]


def test_a_checkpoint_of_another_size_names_its_size(good, tmp_path, capsys, nothing_starts):
    checkpoint, vae = good
    for argv in (serve(checkpoint, vae, tmp_path), evaluate(checkpoint, vae, tmp_path)):   # --official-model: XL
        refused(capsys, argv, checkpoint, f"holds a {SMALL}", "not the CDiT-XL/2", f"--official-model {SMALL}")
    refused(capsys, serve(checkpoint, vae, tmp_path, "--official-model", "CDiT-B/2"), "not the CDiT-B/2")
    assert not (tmp_path / "eval").exists()


def test_an_sd_vae_folder_without_weights(good, tmp_path, capsys, nothing_starts):
    checkpoint, _ = good
    vae = tmp_path / "vae-config-only"
    vae.mkdir()
    (vae / "config.json").write_text("{}")
    for argv in (serve(checkpoint, vae, tmp_path, "--official-model", SMALL),
                 evaluate(checkpoint, vae, tmp_path, "--official-model", SMALL)):
        refused(capsys, argv, vae, "no weights", VAE_WEIGHTS[0])
    refused(capsys, serve(checkpoint, tmp_path / "nowhere", tmp_path), "No SD-VAE at", tmp_path / "nowhere")
    refused(capsys, ["serve", "--official", str(checkpoint), "--data-dir", str(tmp_path)], "--sd-vae DIR")
    refused(capsys, evaluate(checkpoint, "", tmp_path)[:3] + ["--data", "x"], "--sd-vae DIR")


def test_files_that_are_not_official_checkpoints(good, tmp_path, capsys, nothing_starts):
    from nwm.checkpoints import save_checkpoint
    from nwm.models.cdit import CDiT_models
    _, vae = good
    ours = tmp_path / "ours.pt"
    save_checkpoint(ours, model=CDiT_models[SMALL](context_size=4, input_size=8).state_dict(),
                    config={"model": SMALL})
    no_weights = tmp_path / "no-weights.pth.tar"
    torch.save({"state_dict": {"w": torch.zeros(2)}, "epoch": 1}, no_weights)
    not_cdit = tmp_path / "nomad.pth.tar"
    torch.save({"ema": {"vision_encoder.w": torch.zeros(2)}}, not_cdit)
    hostile = tmp_path / "hostile.pth.tar"
    torch.save(Exploit(), hostile)
    bare_pickle = tmp_path / "traj_data.pkl"        # a pickle, but not torch's: a dataset's poses
    bare_pickle.write_bytes(pickle.dumps({"position": [[0.0, 0.0]], "yaw": [0.0]}))
    garbage = tmp_path / "garbage.pth.tar"
    garbage.write_bytes(b"\x00not a checkpoint" * 64)
    cases = [(ours, ("one of this project's checkpoints", "--checkpoint")),
             (no_weights, ("not an official facebook/nwm checkpoint", "no 'ema' or 'model'", "state_dict")),
             (not_cdit, ("not a CDiT's",)),
             (hostile, ("Refusing to load", "allow-list")),
             (bare_pickle, ("not a readable PyTorch checkpoint",)),
             (garbage, ("not a readable PyTorch checkpoint",)),
             (tmp_path / "missing.pth.tar", ("No official checkpoint at", "download"))]
    for path, words in cases:
        refused(capsys, serve(path, vae, tmp_path), path, *words)
        refused(capsys, evaluate(path, vae, tmp_path), path, *words)


class Exploit:
    """A pickle that would run a command when loaded unsafely: the allow-list must refuse it unread."""
    def __reduce__(self):
        import os
        return os.system, ("echo pwned",)


def test_diffusers_missing(good, tmp_path, capsys, monkeypatch, nothing_starts):
    import sys
    checkpoint, vae = good
    monkeypatch.setitem(sys.modules, "diffusers", None)   # as where the `official` extra is not installed
    for argv in (serve(checkpoint, vae, tmp_path, "--official-model", SMALL),
                 evaluate(checkpoint, vae, tmp_path, "--official-model", SMALL)):
        refused(capsys, argv, vae, "diffusers", "pip install -e '.[official]'")


def test_an_official_file_given_as_our_checkpoint_points_to_official(good, tmp_path, capsys):
    checkpoint, _ = good
    refused(capsys, ["eval", "--checkpoint", str(checkpoint), "--data", str(tmp_path), "--out", str(tmp_path / "e")],
            checkpoint, "--official PATH --sd-vae DIR")
