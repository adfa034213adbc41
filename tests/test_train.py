"""Training loops on a tiny embedded-world dataset: they run, log, checkpoint, resume, and run under DDP."""
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml

from nwm.checkpoints import load_checkpoint
from nwm.train.common import read_jsonl

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def tiny_world(tmp_path_factory):
    from nwm.worlds.dataset import make_dataset
    out = tmp_path_factory.mktemp("world")
    make_dataset(out, n_maps=2, n_test_maps=1, trajectories_per_map=2, steps=24, supersample=1, progress=False)
    return out


def _configs(world: Path, runs: Path, steps: int):
    data = {"root": str(world), "train_split": str(world / "splits/train"), "test_split": str(world / "splits/test"),
            "data_config": str(world / "data_config.yaml"), "image_size": 64}
    ae = {"run_name": "ae", "results_dir": str(runs), "data": data, "model": {"channels": [8, 16, 32]},
          "train": {"batch_size": 4, "lr": 1e-3, "total_steps": steps, "log_every": 1, "val_every": 2,
                    "ckpt_every": 2, "threads": 1}}
    wm = {"run_name": "wm", "results_dir": str(runs), "autoencoder": str(runs / "ae/checkpoints/latest.pt"),
          "data": {**data, "context_size": 4, "goals_per_obs": 2, "min_offset": 1, "max_offset": 4,
                   "len_traj_pred": 4},
          "model": {"name": "CDiT-Ti/2", "latent_size": 16}, "diffusion": {"predict_v": True},
          "train": {"batch_size": 2, "lr": 1e-4, "lr_schedule": "cosine", "warmup": 1, "total_steps": steps,
                    "log_every": 1, "val_every": 2, "ckpt_every": 2, "sample_every": 2, "threads": 1,
                    "bf16": True}}
    return ae, wm


@pytest.mark.slow
def test_autoencoder_and_world_model_train_log_and_resume(tiny_world, tmp_path):
    from nwm.train import autoencoder, world_model
    ae_cfg, wm_cfg = _configs(tiny_world, tmp_path, steps=4)
    ae_path = autoencoder.train(ae_cfg, progress=False)
    ae_ckpt = load_checkpoint(ae_path)
    assert ae_ckpt["train_steps"] == 4 and float(ae_ckpt["ema"]["scale"]) > 0
    # an autoencoder fine-tune starts from the source's EMA: at lr 0 its weights stay exactly those
    ae_tune = {**ae_cfg, "run_name": "ae-tune", "from_checkpoint": str(ae_path),
               "train": {**ae_cfg["train"], "lr": 0.0, "total_steps": 2}}
    tuned_ae = load_checkpoint(autoencoder.train(ae_tune, progress=False))
    for key, value in ae_ckpt["ema"].items():
        torch.testing.assert_close(tuned_ae["ema"][key], value)

    latest = world_model.train(wm_cfg, max_steps=2, progress=False)  # stop early, then resume
    assert load_checkpoint(latest)["train_steps"] == 2
    world_model.train(wm_cfg, progress=False)
    ckpt = load_checkpoint(latest)
    assert ckpt["train_steps"] == 4 and set(ckpt) >= {"model", "ema", "opt", "config", "train_steps"}
    log = read_jsonl(tmp_path / "wm" / "log.jsonl")
    assert [r["step"] for r in log] == [1, 2, 3, 4]
    assert all("test_loss" in r and "test_loss_shuffled" in r for r in log if r["step"] % 2 == 0)
    assert all(r["action_sensitivity"] == pytest.approx(r["test_loss_shuffled"] - r["test_loss"])
               for r in log if "test_loss" in r)
    assert (tmp_path / "wm" / "samples" / "0000002.png").is_file()

    from nwm.world_model import WorldModel
    wm = WorldModel.from_checkpoint(latest, device="cpu")  # the inference side reads what training wrote
    assert wm.context_size == 4 and wm.spacing == pytest.approx(0.25)
    assert wm.max_time_shift == 4  # the config's data.max_offset: rollouts warn beyond it

    from nwm.train.ship import ship
    manifest = tmp_path / "shipped" / "manifest.json"
    ship("tiny", autoencoder=ae_path, world_model=latest, manifest=manifest, description="tiny test model")
    entry = ship("tiny", autoencoder=ae_path, world_model=latest, manifest=manifest)  # re-shipped, e.g. with metrics
    assert entry["description"] == "tiny test model"  # kept unless a new one is given
    shipped = WorldModel.from_shipped(manifest=manifest, device="cpu")  # the manifest's default
    assert entry["components"]["world_model"]["train_steps"] == 4
    for k, v in shipped.cdit.state_dict().items():  # the shipped weights are the EMA, stored in float16
        assert v.dtype == torch.float32
        torch.testing.assert_close(v, ckpt["ema"][k].half().float(), rtol=0, atol=0)

    # a fine-tune of those weights: its manifest row counts the steps behind them too
    tune_cfg = {**wm_cfg, "run_name": "wm-tune", "from_checkpoint": str(latest),
                "train": {**wm_cfg["train"], "total_steps": 2}}
    tuned = world_model.train(tune_cfg, progress=False)
    entry = ship("tuned", autoencoder=ae_path, world_model=tuned, manifest=manifest)["components"]["world_model"]
    assert entry["train_steps"] == 4 + 2
    assert entry["fine_tuned_from"] == {"checkpoint": str(latest), "train_steps": 4, "fine_tune_steps": 2}
    assert load_checkpoint(manifest.parent / "tuned" / "world_model.pt")["train_steps"] == 6

    # a fine-tune of a shipped file: its train_steps already count the whole lineage (4 + 2), counted once
    shipped_file = manifest.parent / "tuned" / "world_model.pt"
    again_cfg = {**tune_cfg, "run_name": "wm-tune-shipped", "from_checkpoint": str(shipped_file)}
    again = world_model.train(again_cfg, progress=False)
    entry = ship("tuned-again", autoencoder=ae_path, world_model=again, manifest=manifest)["components"]["world_model"]
    assert entry["fine_tuned_from"] == {"checkpoint": str(shipped_file), "train_steps": 6, "fine_tune_steps": 2}
    assert entry["train_steps"] == 6 + 2

    import cv2

    from nwm.train.plot import plot_log
    png = plot_log(tmp_path / "wm" / "log.jsonl", tmp_path / "loss.png")
    assert cv2.imread(str(png)).shape == (420 + 280, 900, 3)   # the losses, then the action sensitivity below


@pytest.mark.slow
def test_two_process_gloo_ddp_run(tiny_world, tmp_path):
    from nwm.train import autoencoder
    ae_cfg, wm_cfg = _configs(tiny_world, tmp_path, steps=2)
    autoencoder.train(ae_cfg, progress=False)
    wm_cfg["train"].update(bf16=False, own_context=1.0, own_context_frames=2)  # every step imagines, in fp32
    config = tmp_path / "wm.yaml"
    config.write_text(yaml.safe_dump(wm_cfg))
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(REPO)}
    result = subprocess.run([sys.executable, "-m", "torch.distributed.run", "--nproc-per-node=2", "--master-port=29517",
                             "-m", "nwm.train.world_model", str(config)], env=env, capture_output=True, text=True,
                            timeout=240)
    assert result.returncode == 0, result.stderr[-2000:]
    ckpt = load_checkpoint(tmp_path / "wm" / "checkpoints" / "latest.pt")
    assert ckpt["train_steps"] == 2


@pytest.mark.slow
def test_unlabeled_video_mode_trains_without_the_action_term(tiny_world, tmp_path):
    from nwm.train import autoencoder, world_model
    from nwm.world_model import WorldModel
    ae_cfg, wm_cfg = _configs(tiny_world, tmp_path, steps=2)
    autoencoder.train(ae_cfg, progress=False)
    wm_cfg["train"].update(use_actions=False, own_context=1.0)  # its imagined context follows no actions either
    latest = world_model.train(wm_cfg, progress=False)
    wm = WorldModel.from_checkpoint(latest, device="cpu")
    assert wm.use_actions is False
    context = torch.randn(2, 4, 4, 16, 16)
    a = wm.predict(context, torch.tensor([[0.25, 0.0, 0.0]] * 2), 1, wm.sampler("ddim", 2), seed=3)
    b = wm.predict(context, torch.tensor([[-0.5, 0.3, 1.0]] * 2), 1, wm.sampler("ddim", 2), seed=3)
    torch.testing.assert_close(a, b)  # time shift only: the action cannot change the prediction


def test_a_run_stops_at_its_schedules_end_at_stop_at_or_after_max_steps_and_a_finished_one_stays_put():
    from dataclasses import replace
    from nwm.train.common import stop_step
    from nwm.train.config import TrainConfig
    tc = TrainConfig(batch_size=1, lr=1e-3, total_steps=12000)
    assert stop_step(0, tc) == 12000 and stop_step(0, tc, max_steps=100) == 100
    assert stop_step(0, replace(tc, stop_at=4750)) == 4750                    # the schedule still runs to 12,000
    assert stop_step(4750, replace(tc, stop_at=4750), max_steps=10) == 4750   # reached: nothing more to do
    assert stop_step(9000, replace(tc, stop_at=4750)) == 9000  # a later run's checkpoint is never trained on
    assert stop_step(11990, tc, max_steps=100) == 12000


def test_context_noise_draws_one_std_per_frame_within_the_bound_and_zero_is_the_official_clean_context():
    from nwm.train.world_model import noisy_context
    x_cond = torch.randn(64, 4, 4, 16, 16)
    clean, no_std = noisy_context(x_cond, 0.0, torch.Generator().manual_seed(0))
    assert clean is x_cond and no_std is None
    noisy, std = noisy_context(x_cond, 0.5, torch.Generator().manual_seed(0))
    frame_std = (noisy - x_cond).std(dim=(2, 3, 4))  # (64, 4): one level per context frame
    torch.testing.assert_close(frame_std, std, atol=0.03, rtol=0.05)  # the returned stds are the ones applied
    assert frame_std.max() < 0.5 * 1.1 and frame_std.min() < 0.05
    assert 0.2 < frame_std.mean() < 0.3  # U(0, 0.5) has mean 0.25
    assert frame_std[:, 0].sub(frame_std[:, 1]).abs().mean() > 0.05  # frames are noised independently
    again, _ = noisy_context(x_cond, 0.5, torch.Generator().manual_seed(0))
    torch.testing.assert_close(again, noisy)  # the training generator makes it reproducible on resume


def test_own_context_ends_each_window_in_the_imagined_rollout_from_the_true_frames_before_it(tiny_world):
    from nwm.data import actions as A
    from nwm.data.datasets import TrainingDataset, TrajectorySplit
    from nwm.train.world_model import LatentBatches
    split = TrajectorySplit.open(tiny_world, tiny_world / "splits/train", data_config=tiny_world / "data_config.yaml",
                                 progress=False)
    # Channel 0 of each latent holds its frame index and channel 1 its trajectory: a window says what it holds.
    latents = {}
    for i, name in enumerate(split.names):
        z = torch.zeros(split.length(name), 4, 16, 16)
        z[:, 0], z[:, 1] = torch.arange(split.length(name)).float()[:, None, None], i
        latents[name] = z.half()
    ds = TrainingDataset(split, context_size=4, len_traj_pred=4, min_offset=1, max_offset=4, goals_per_obs=2)
    calls = []

    def imagine(window, steps):  # stands in for the EMA model's rollout: frames "1000", "1001"
        calls.append((window.clone(), steps.clone()))
        return 1000 + torch.arange(steps.shape[1]).float()[None, :, None, None, None].expand(len(window), -1, 4, 16, 16)

    true = LatentBatches(ds, latents, torch.Generator().manual_seed(5)).sample(16)
    own = LatentBatches(ds, latents, torch.Generator().manual_seed(5)).sample(16, imagined=2, imagine=imagine)
    (window, steps), = calls
    true_ctx, own_ctx = true[0][::2, :, 0, 0, 0], own[0][::2, :, 0, 0, 0]  # (B, ctx) frame indices
    torch.testing.assert_close(own_ctx[:, 2:], torch.tensor([[1000.0, 1001.0]]).expand(16, 2))
    torch.testing.assert_close(own_ctx[:, :2], true_ctx[:, :2])  # the true frames the rollout did not replace
    curr = true_ctx[:, -1].long()
    expected_window = (curr[:, None] - torch.arange(5, 1, -1)).clamp(min=0)  # 4 true frames, 2 before the end
    torch.testing.assert_close(window[:, :, 0, 0, 0], expected_window.float())
    assert (curr < 5).any()  # a window at the trajectory's start repeats its first frame
    for b in range(16):  # the rollout follows the true steps into the frames it replaces
        poses = split.poses[split.names[int(true[0][2 * b, 0, 1, 0, 0])]]
        frames = [max(int(curr[b]) - j, 0) for j in (2, 1, 0)]
        expected = A.relative_pose(poses[frames[:-1]], poses[frames[1:]])
        np.testing.assert_allclose(steps[b].numpy(), expected, atol=1e-6)
    for true_item, own_item in zip(true[1:], own[1:]):  # goals, actions and time shifts are untouched
        torch.testing.assert_close(true_item, own_item)


def test_imagined_frames_is_zero_with_the_official_setting_and_else_spans_one_to_the_maximum():
    from nwm.train.world_model import imagined_frames
    draws = lambda p: [imagined_frames(p, 3, torch.Generator().manual_seed(s)) for s in range(400)]
    assert set(draws(0.0)) == {0}
    assert set(draws(1.0)) == {1, 2, 3}
    half = draws(0.5)
    assert set(half) == {0, 1, 2, 3} and 0.4 < np.mean([d > 0 for d in half]) < 0.6


def test_config_overrides_set_dotted_keys_without_touching_the_base():
    from nwm.train.common import parse_override, with_overrides
    base = {"train": {"lr": 3e-4}, "diffusion": {"predict_v": True}}
    overrides = dict(parse_override(o) for o in ["diffusion.predict_v=false", "train.lr=8e-5", "run_name=eps",
                                                 "data.offsets=[-64, 64]", "train.schedule=constant"])
    assert overrides == {"diffusion.predict_v": False, "train.lr": 8e-5, "run_name": "eps",
                         "data.offsets": [-64, 64], "train.schedule": "constant"}
    config = with_overrides(base, overrides)
    assert config == {"train": {"lr": 8e-5, "schedule": "constant"}, "diffusion": {"predict_v": False},
                      "run_name": "eps", "data": {"offsets": [-64, 64]}}
    assert base == {"train": {"lr": 3e-4}, "diffusion": {"predict_v": True}}
    for bad in ("predict_v", "=1"):
        with pytest.raises(ValueError, match="KEY=VALUE"):
            parse_override(bad)
    with pytest.raises(ValueError, match="not a section"):
        with_overrides(base, {"train.lr.x": 1})


@pytest.mark.slow
def test_cli_set_trains_an_eps_arm_on_the_latents_of_another_run(tiny_world, tmp_path):
    from nwm.cli import main
    from nwm.train import autoencoder, world_model
    from nwm.world_model import WorldModel
    ae_cfg, wm_cfg = _configs(tiny_world, tmp_path, steps=2)
    autoencoder.train(ae_cfg, progress=False)
    world_model.train(wm_cfg, progress=False)  # encodes the frames into tmp_path/wm
    cached = (tmp_path / "wm" / "latents_train.pt").stat().st_mtime_ns
    config = tmp_path / "wm.yaml"
    config.write_text(yaml.safe_dump(wm_cfg))
    assert main(["train", "world-model", str(config), "--set", "diffusion.predict_v=false", "--set", "run_name=eps",
                 "--set", f"latents_dir={tmp_path / 'wm'}"]) == 0
    assert not (tmp_path / "eps" / "latents_train.pt").exists()  # the shared cache was read, not rebuilt
    assert (tmp_path / "wm" / "latents_train.pt").stat().st_mtime_ns == cached
    ckpt = load_checkpoint(tmp_path / "eps" / "checkpoints" / "latest.pt")
    assert ckpt["config"]["diffusion"] == {"predict_v": False} and ckpt["train_steps"] == 2
    wm = WorldModel.from_checkpoint(tmp_path / "eps" / "checkpoints" / "latest.pt", device="cpu")
    assert dict(wm.diffusion_kwargs) == {"predict_v": False}


@pytest.mark.slow
def test_context_noise_levels_fine_tune_from_a_model_without_them_and_tell_the_model_each_frames_std(
        tiny_world, tmp_path, monkeypatch):
    from nwm.models.cdit import CDiT
    from nwm.train import autoencoder, world_model
    from nwm.world_model import WorldModel
    ae_cfg, wm_cfg = _configs(tiny_world, tmp_path, steps=2)
    autoencoder.train(ae_cfg, progress=False)
    plain = world_model.train(wm_cfg, progress=False)
    leveled_cfg = {**wm_cfg, "run_name": "leveled", "from_checkpoint": str(plain),
                   "latents_dir": str(tmp_path / "wm"),
                   "model": {**wm_cfg["model"], "context_noise_embedding": True, "rollout_context_noise": 0.1},
                   "train": {**wm_cfg["train"], "context_noise": 0.5, "lr": 0.0, "warmup": 0}}
    seen = []
    embed = CDiT.embed_context
    monkeypatch.setattr(CDiT, "embed_context", lambda self, x_cond, context_noise=None: seen.append(
        (x_cond.shape, context_noise)) or embed(self, x_cond, context_noise))
    latest = world_model.train(leveled_cfg, max_steps=1, progress=False)
    monkeypatch.undo()
    shape, levels = seen[0]  # the first training forward pass
    assert levels is not None and levels.shape == shape[:2]
    assert 0 <= levels.min() and levels.max() <= 0.5 and levels.std() > 0  # one std per frame, as noised
    ckpt = load_checkpoint(latest)
    assert ckpt["config"]["context_noise_embedding"] and ckpt["config"]["rollout_context_noise"] == 0.1
    before = load_checkpoint(plain)["ema"]
    for k, v in ckpt["model"].items():  # lr 0: the fine-tune starts from the plain run, its embedder at zero
        if k.startswith("context_noise_embedder.mlp.2"):
            assert v.abs().max() == 0
        elif not k.startswith("context_noise_embedder."):
            torch.testing.assert_close(v, before[k])
    wm = WorldModel.from_checkpoint(latest, device="cpu")
    assert wm.cdit.context_noise_embedder is not None and wm.rollout_context_noise == 0.1


def _decoder_config(world: Path, runs: Path, steps: int) -> dict:
    data = _configs(world, runs, steps)[0]["data"]
    return {"run_name": "decoder", "results_dir": str(runs), "from_checkpoint": str(runs / "ae/checkpoints/latest.pt"),
            "world_model": str(runs / "wm/checkpoints/latest.pt"), "data": data,
            "predictions": {"n_rollouts": 2, "n_val_rollouts": 1, "steps": 2, "fps": 4, "batch_size": 2,
                            "feedback": ["decode", "latent"], "precision": "fp32"},
            "train": {"batch_size": 4, "lr": 1e-3, "total_steps": steps, "warmup": 1, "prediction_weight": 1.0,
                      "cycle_weight": 1.0, "log_every": 1, "val_every": 2, "ckpt_every": 2, "threads": 1}}


@pytest.mark.slow
def test_decoder_fine_tune_changes_only_the_decoder_and_ships_under_the_kept_world_model(tiny_world, tmp_path):
    from nwm.train import autoencoder, decoder, world_model
    from nwm.train.ship import ship
    from nwm.checkpoints import CheckpointError
    ae_cfg, wm_cfg = _configs(tiny_world, tmp_path, steps=2)
    ae_path = autoencoder.train(ae_cfg, progress=False)
    wm_path = world_model.train(wm_cfg, progress=False)
    cfg = _decoder_config(tiny_world, tmp_path, steps=4)
    latest = decoder.train(cfg, max_steps=2, progress=False)  # stop early, then resume
    run = tmp_path / "decoder"
    cached = run / "predictions_train.pt"
    stored = torch.load(cached, weights_only=True)["contents"]
    assert stored["latents"].shape == (2 * 2 * 2, 4, 16, 16)  # rollouts x steps x feedback modes
    assert stored["targets"].shape == (8, 64, 64, 3) and stored["targets"].dtype == torch.uint8
    mtime = cached.stat().st_mtime_ns
    decoder.train(cfg, progress=False)
    assert cached.stat().st_mtime_ns == mtime  # the resumed run reads the cached rollouts
    log = read_jsonl(run / "log.jsonl")
    assert [r["step"] for r in log] == [1, 2, 3, 4]
    assert all({"loss", "reconstruction_loss", "prediction_loss", "cycle_loss"} <= set(r) for r in log)
    assert all(np.isfinite(r["test_prediction_psnr"]) and r["test_psnr"] > 0 for r in log if r["step"] % 2 == 0)

    source, tuned = (load_checkpoint(p)["ema"] for p in (ae_path, latest))
    assert load_checkpoint(latest)["train_steps"] == 4
    for k, v in source.items():
        if k.startswith("decoder.") and v.is_floating_point() and v.dim() > 1:
            assert not torch.equal(v, tuned[k]), k
        elif not k.startswith("decoder."):
            assert torch.equal(v, tuned[k]), k  # the encoder and the latent scale: the world model's latents

    manifest = tmp_path / "shipped" / "manifest.json"
    ship("tiny", autoencoder=ae_path, world_model=wm_path, manifest=manifest)
    wm_row = json.loads(manifest.read_text())["models"]["tiny"]["components"]["world_model"]
    entry = ship("tiny", autoencoder=latest, world_model=None, manifest=manifest)
    assert entry["components"]["world_model"] == wm_row  # kept as shipped
    row = entry["components"]["autoencoder"]
    assert row["train_steps"] == 2 + 4
    assert row["fine_tuned_from"] == {"checkpoint": str(ae_path), "train_steps": 2, "fine_tune_steps": 4}
    shipped = load_checkpoint(manifest.parent / "tiny" / "autoencoder.pt")["model"]
    assert all(torch.equal(shipped[k], tuned[k]) for k in tuned)

    other_cfg = {**ae_cfg, "run_name": "ae-other", "train": {**ae_cfg["train"], "seed": 5}}
    other = autoencoder.train(other_cfg, progress=False)  # another encoder: the world model's latents would change
    with pytest.raises(CheckpointError, match="encoder"):
        ship("tiny", autoencoder=other, world_model=None, manifest=manifest)
    with pytest.raises(CheckpointError, match="no shipped model"):
        ship("absent", autoencoder=latest, world_model=None, manifest=manifest)


def test_decoder_losses_train_only_the_decoder_and_score_a_true_latent_as_its_reconstruction():
    from nwm.models.autoencoder import TinyAutoencoder
    from nwm.train.decoder import decoder_losses
    torch.manual_seed(0)
    ae = TinyAutoencoder(64, (8, 16, 32)).requires_grad_(False)
    ae.decoder.requires_grad_(True)
    ae.scale.fill_(1.7)
    frames = torch.rand(3, 3, 64, 64) * 2 - 1
    with torch.no_grad():
        true_latents = ae.encode(frames)
    terms = decoder_losses(ae, frames, true_latents, frames)
    # a prediction that is the truth's own latent is decoded as the round trip is: the same loss
    torch.testing.assert_close(terms["prediction"], terms["reconstruction"])
    sum(terms.values()).backward()
    assert all(p.grad is None for p in ae.encoder.parameters())
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in ae.decoder.parameters())
    # the cycle term: how far decode -> re-encode feedback moves a prediction
    predicted = torch.randn(3, 4, 16, 16)
    with torch.no_grad():
        moved = torch.nn.functional.mse_loss(ae.encode(ae.decode(predicted)), predicted)
        torch.testing.assert_close(decoder_losses(ae, frames, predicted, frames)["cycle"], moved)


SHIPPED = {"autoencoder": "embedded_autoencoder", "world_model": "embedded_world_model",
           "decoder": "embedded_decoder", "policy": "embedded_nomad", "goal_distance": "embedded_goal_distance"}


@pytest.mark.parametrize("trainer", sorted(SHIPPED))
def test_a_config_key_no_trainer_reads_is_refused_with_the_key_and_the_file(trainer, tmp_path):
    import importlib
    from nwm.train.common import load_config
    from nwm.train.config import ConfigError
    train = importlib.import_module(f"nwm.train.{trainer}").train
    config = yaml.safe_load((REPO / "configs" / f"{SHIPPED[trainer]}.yaml").read_text())
    config["train"]["ema_decy"] = 0.9  # a typo: it must not train silently at the default
    path = tmp_path / "typo.yaml"
    path.write_text(yaml.safe_dump(config))
    with pytest.raises(ConfigError, match=rf"{path}: unknown key train\.ema_decy"):
        train(load_config(path), progress=False)
    config["train"].pop("ema_decy")
    config["train"]["lr"] = "fast"
    with pytest.raises(ConfigError, match=r"the config: train\.lr must be float, got 'fast'"):
        train(config, progress=False)  # a dict not read from a file
    del config["train"]["lr"]
    with pytest.raises(ConfigError, match=r"missing key train\.lr"):
        train(config, progress=False)
    config["train"].update(lr=1e-3, lr_schedule="linear")
    with pytest.raises(ConfigError, match=r"train\.lr_schedule must be 'constant' or 'cosine', got 'linear'"):
        train(config, progress=False)


@pytest.mark.parametrize("trainer", sorted(SHIPPED))
def test_the_shipped_configs_parse_with_their_recipes_defaults(trainer):
    import importlib
    from nwm.train.common import load_config
    from nwm.train.config import parse_config
    module = importlib.import_module(f"nwm.train.{trainer}")
    schema = {"autoencoder": "AutoencoderConfig", "world_model": "WorldModelConfig", "decoder": "DecoderConfig",
              "policy": "PolicyConfig", "goal_distance": "GoalDistanceConfig"}[trainer]
    config = parse_config(load_config(REPO / "configs" / f"{SHIPPED[trainer]}.yaml"), getattr(module, schema))
    assert config.train.bf16 == (False if trainer == "policy" else "auto")
    # the EMA each recipe trained its shipped weights with
    assert (config.train.ema_decay, config.train.ema_warmup, config.train.ema_power) == {
        "autoencoder": (0.999, True, None), "world_model": (0.9995, True, None), "decoder": (0.99, False, None),
        "policy": (0.9999, False, 0.75), "goal_distance": (0.999, True, None)}[trainer]
    assert config.train.grad_clip == (10.0 if trainer in ("world_model", "policy", "goal_distance") else None)


def test_ema_decay_schedules_match_the_official_the_ramped_and_nomads():
    from dataclasses import replace
    from nwm.train.common import ema_decay_at
    from nwm.train.config import TrainConfig
    official = TrainConfig(batch_size=1, lr=1e-3, total_steps=10, ema_decay=0.9999)
    assert ema_decay_at(1, official) == ema_decay_at(5000, official) == 0.9999
    ramped = replace(official, ema_warmup=True)
    for s in (0, 1, 10, 100_000):  # after the optimiser step that had s steps before it: (1 + s) / (10 + s)
        assert ema_decay_at(s + 1, ramped) == pytest.approx(min(0.9999, (1 + s) / (10 + s)))
    nomad = replace(official, ema_power=0.75)
    for n in (1, 2, 100, 10**7):  # diffusers EMAModel(power=0.75) after n optimiser steps
        assert ema_decay_at(n, nomad) == pytest.approx(min(0.9999, 1 - (1 + n) ** -0.75))


def _trainer_config(trainer: str, world: Path, runs: Path, steps: int) -> dict:
    if trainer == "autoencoder":
        return _configs(world, runs, steps)[0]
    config = yaml.safe_load((REPO / "configs" / "embedded_nomad.yaml").read_text())
    config["data"] = _configs(world, runs, steps)[0]["data"]
    config["results_dir"] = str(runs)
    config["train"].update(batch_size=4, total_steps=steps, warmup=1, log_every=1, val_every=2, ckpt_every=2)
    return config


@pytest.mark.parametrize("trainer", ["autoencoder", "policy"])
def test_the_shared_loop_resumes_at_the_checkpoints_step_and_updates_the_ema(trainer, tiny_world, tmp_path):
    import importlib
    from nwm.train.common import lr_at
    from nwm.train.config import TrainConfig
    train = importlib.import_module(f"nwm.train.{trainer}").train
    config = _trainer_config(trainer, tiny_world, tmp_path, steps=4)
    latest = train(config, max_steps=2, progress=False)
    first = load_checkpoint(latest)
    assert first["train_steps"] == 2 and {"model", "ema", "opt", "config"} <= set(first)
    moved = [k for k, v in first["ema"].items() if v.is_floating_point() and not torch.equal(v, first["model"][k])]
    assert moved  # the EMA is its own average, not a copy of the weights
    train(config, progress=False)  # resumes at step 2, runs 3 and 4
    last = load_checkpoint(latest)
    assert last["train_steps"] == 4
    assert any(not torch.equal(first["ema"][k], last["ema"][k]) for k in moved)  # and kept averaging
    log = read_jsonl(tmp_path / config["run_name"] / "log.jsonl")
    assert [r["step"] for r in log] == [1, 2, 3, 4]
    tc = config["train"]
    schedule = TrainConfig(batch_size=1, lr=tc["lr"], total_steps=4, warmup=tc.get("warmup", 100),
                           lr_schedule=tc.get("lr_schedule", "cosine"))
    assert [r["lr"] for r in log] == pytest.approx([lr_at(s, schedule) for s in range(4)])  # step 3 at lr_at(2)
    assert [("bf16" in r) for r in log] == [True, False, True, False]  # said once per session, at its start
    assert all(("test_psnr" if trainer == "autoencoder" else "test_loss") in r for r in log[1::2])


@pytest.mark.parametrize("probe, uses_bf16", [((0.02, 0.03), False), ((2.0, 1.5), True)])
def test_bf16_auto_trains_in_the_precision_nwm_precision_measures_faster(probe, uses_bf16, tiny_world, tmp_path,
                                                                         monkeypatch):
    import nwm.precision
    from nwm.precision import Bf16Probe
    from nwm.train import autoencoder
    monkeypatch.setattr(nwm.precision, "probe", lambda device="cpu": Bf16Probe("cpu", *probe))
    autocasts = []
    real_autocast = torch.autocast
    monkeypatch.setattr(torch, "autocast", lambda *args, **kwargs: autocasts.append(kwargs.get("enabled", True))
                        or real_autocast(*args, **kwargs))
    config = _configs(tiny_world, tmp_path, steps=1)[0]
    config["train"]["bf16"] = "auto"
    autoencoder.train(config, progress=False)
    assert autocasts == [uses_bf16]  # one training step, in the measured precision
    record, = read_jsonl(tmp_path / "ae" / "log.jsonl")
    assert record["bf16"] is uses_bf16 and f"bf16 GEMM {probe[0]:.2f}x" in record["bf16_why"]


def test_precision_auto_is_chosen_once_per_run_and_kept_across_resumes(tmp_path, monkeypatch):
    """A probe near its threshold chose bf16 at one start of a run and fp32 at its resume: now the first start's
    choice is kept in the run folder; asking for bf16 or fp32 outright is never overruled by it."""
    from nwm import precision
    from nwm.train.common import run_precision
    cpu = torch.device("cpu")
    answers = iter([(True, "bf16 measured 1.3x"), (False, "fp32 measured faster")])
    monkeypatch.setattr(precision, "resolve_bf16", lambda asked, device: next(answers) if asked == "auto"
                        else (asked is True, "asked"))
    assert run_precision(tmp_path, "auto", cpu) == (True, "bf16 measured 1.3x")
    assert run_precision(tmp_path, "auto", cpu) == (True, "kept from the run's first start (bf16 measured 1.3x)")
    assert run_precision(tmp_path, False, cpu) == (False, "asked")
    assert run_precision(tmp_path / "other-run", "auto", cpu) == (False, "fp32 measured faster")


def test_training_says_while_the_world_model_ignores_its_actions():
    """Every evaluation prints the action sensitivity and its trend; near zero (a user's 600-step run: the loss
    with shuffled actions equal to four digits) it says in words that the model ignores its actions."""
    from nwm.train.world_model import WorldModelTrainer
    trainer = WorldModelTrainer.__new__(WorldModelTrainer)   # said() needs no model, data or run
    trainer.last_sensitivity = None
    ignoring = trainer.said({"step": 600, "test_loss": 0.2817, "test_loss_shuffled": 0.2818,
                             "action_sensitivity": 0.0001})
    assert ignoring.startswith("step 600: test loss 0.2817, with shuffled actions 0.2818: action sensitivity +0.0001")
    assert "does not use its actions yet" in ignoring and "nwm data check" in ignoring
    using = trainer.said({"step": 1000, "test_loss": 0.20, "test_loss_shuffled": 0.26, "action_sensitivity": 0.06})
    assert using == "step 1000: test loss 0.2000, with shuffled actions 0.2600: action sensitivity +0.0600 (+30.0%, " \
                    "up from +0.0001)"


def test_a_run_asking_for_threads_other_jobs_hold_is_warned():
    """2 threads beside another job ran 4.7x slower per step than 1 on a 2-core machine: said before the run."""
    from nwm.train.common import crowded_threads
    words = crowded_threads(2, load=1.2, cores=2)
    assert words.startswith("train.threads=2, but other jobs already load 1.2 of this machine's 2 cores")
    assert "--set train.threads=1" in words
    assert crowded_threads(2, load=0.1, cores=2) is None      # a free machine: two threads are welcome
    assert crowded_threads(1, load=3.0, cores=2) is None      # one thread: nothing to give back
    assert crowded_threads(4, load=2.0, cores=16) is None


def test_the_plot_draws_the_action_sensitivity_with_its_zero_line(tmp_path):
    import json

    import cv2

    from nwm.train.plot import plot_log
    rows = [{"step": 50 * i, "loss": 0.5 / (i + 1), "test_loss": 0.3, "test_loss_shuffled": 0.3 + d,
             "action_sensitivity": d} for i, d in enumerate([-0.01, 0.0, 0.02, 0.05])]
    log = tmp_path / "log.jsonl"
    log.write_text("\n".join(json.dumps(r) for r in rows))
    img = cv2.imread(str(plot_log(log, tmp_path / "p.png")))
    assert img.shape == (700, 900, 3)
    below = img[420:]
    grey = np.all(below == (160, 160, 160), axis=2).sum(1)   # the zero line: one row of grey across the panel
    assert grey.max() > 600
    drawn = np.any(below != 255, axis=2).sum()
    assert drawn > 2000                                        # the curve, the frame, the labels
    no_sensitivity = tmp_path / "ae.jsonl"
    no_sensitivity.write_text("\n".join(json.dumps({"step": r["step"], "loss": r["loss"]}) for r in rows))
    assert cv2.imread(str(plot_log(no_sensitivity, tmp_path / "ae.png"))).shape == (420, 900, 3)
