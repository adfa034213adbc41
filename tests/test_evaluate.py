"""`nwm eval` protocols on a tiny embedded-world dataset, and what blur cannot fool: hard retrieval, the
blur-oracle null, the sharpness ratio, the official sampler's rows, paired error bars and provenance."""
import argparse
import hashlib
import subprocess
from dataclasses import replace

import numpy as np

import pytest
import torch

from nwm.data.datasets import TrajectorySplit
from nwm.data.source import DataSource
from nwm.data.transforms import images_to_tensor
from nwm.evaluate import EvalSettings, evaluate
from nwm.evaluation.oracle import HARD_CANDIDATES, HARD_DISTANCE, Oracle, nearest, reachable
from nwm.evaluation.provenance import provenance, world_of
from nwm.evaluation.report import format_table
from nwm.models.autoencoder import TinyAutoencoder
from nwm.models.cdit import CDiT_models
from nwm.world_model import WorldModel
from nwm.worlds.explore import ROBOT_RADIUS
from nwm.worlds.maps import WorldMap


@pytest.fixture(scope="module")
def tiny_world(tmp_path_factory):
    from nwm.worlds.dataset import make_dataset
    out = tmp_path_factory.mktemp("world")
    make_dataset(out, n_maps=1, n_test_maps=1, trajectories_per_map=2, steps=40, supersample=2, progress=False)
    return out


def test_retrieval_finds_the_truth_and_rejects_the_context_view(tiny_world):
    split = TrajectorySplit.open(tiny_world, tiny_world / "splits/test", data_config=tiny_world / "data_config.yaml")
    oracle = Oracle(tiny_world, 64)
    name = split.names[0]
    poses = split.poses[name]
    target, context, other = poses[20], poses[12], poses[30]
    cands = oracle.coarse_candidates(target, context, other)
    assert cands.shape == (9, 3) and np.allclose(cands[0], target) and np.allclose(cands[7], context)
    views = oracle.views(name, cands)
    truth = oracle.views(name, target[None])
    assert oracle.hits(truth, views)
    wrong = oracle.views(name, context[None])
    assert not oracle.hits(wrong, views)
    # the stored frame (JPEG) of a pose is nearest to the render of that pose
    stored = images_to_tensor(split.frames.frames(name, [20]))
    assert oracle.hits(stored, views)


@pytest.mark.slow  # over 10 s on the 2-core CPU
def test_evaluate_reports_every_protocol_and_correct_baselines(tiny_world, tmp_path):
    torch.manual_seed(0)
    wm = WorldModel(CDiT_models["CDiT-Ti/2"](context_size=4, input_size=16), TinyAutoencoder(64), device="cpu")
    settings = EvalSettings(horizons=(1, 4), shuffle_horizon=4, n_one_shot=6, n_rollouts=3, rollout_steps=4,
                            steps=2, batch_size=4, feedback_modes=("latent", "decode"), rollout_blocks=(1, 2))
    results = evaluate(wm, DataSource.from_options(tiny_world), settings=settings, out_dir=tmp_path, progress=False)
    one = results["one_shot"]
    assert set(one) >= {"k1", "k4", "shuffled_actions"}
    for k in ("k1", "k4"):
        assert one[k]["n"] == 6
        assert 0 <= one[k]["model_hit"] <= 1 and 0 <= one[k]["ae_hit"] <= 1
    # copy-last is scored against the true target: nearer frames are more alike than farther ones
    assert one["k1"]["copy_psnr"] > one["k4"]["copy_psnr"]
    assert 0.0 <= one["shuffled_actions"]["true_nearer_fraction"] <= 1.0
    assert [(r["feedback"], r["block"]) for r in results["rollouts"]] == [
        ("latent", 1), ("decode", 1), ("latent", 2), ("decode", 2)]
    assert len(results["rollouts"][0]["per_step"]["model_psnr"]) == 4
    assert all(r["context_noise"] == 0.0 for r in results["rollouts"])  # a model without levels feeds back clean
    plain, blocked = results["rollouts"][0]["per_step"], results["rollouts"][2]["per_step"]
    assert plain["mean_psnr"] == blocked["mean_psnr"]  # the same rollouts, scored against the same truth
    assert (tmp_path / "eval.json").is_file() and (tmp_path / "rollouts.png").is_file()
    assert (tmp_path / "rollouts_block2.png").is_file()
    assert "retrieval" in format_table(results) and "fed back every 2 steps" in format_table(results)


def test_a_test_only_world_takes_its_mean_frame_from_another_datasets_training_split(tiny_world, tmp_path):
    from nwm.worlds.dataset import make_dataset
    validation = tmp_path / "validation"  # held-out maps of another seed, no training split of its own
    make_dataset(validation, n_maps=1, n_test_maps=1, trajectories_per_map=1, steps=40, seed=7, split="test",
                 supersample=1, progress=False)
    assert not (validation / "splits" / "train").exists()
    wm = WorldModel(CDiT_models["CDiT-Ti/2"](context_size=4, input_size=16), TinyAutoencoder(64), device="cpu")
    settings = EvalSettings(horizons=(1,), n_one_shot=2, n_rollouts=1, rollout_steps=2, steps=2, batch_size=2,
                            feedback_modes=("latent",))
    common = dict(settings=settings, progress=False)
    results = evaluate(wm, DataSource.from_options(validation), train_data=DataSource.from_options(tiny_world),
                       **common)
    assert results["mean_frame_dataset"] == str(tiny_world) and results["dataset"] == str(validation)
    with pytest.raises(FileNotFoundError):  # else the mean frame is looked for in the validation world: no train split
        evaluate(wm, DataSource.from_options(validation), **common)
    one_shot_only = evaluate(wm, DataSource.from_options(validation), train_data=DataSource.from_options(tiny_world),
                             settings=replace(settings, n_rollouts=0), progress=False, out_dir=tmp_path / "one-shot")
    assert one_shot_only["rollouts"] == [] and one_shot_only["one_shot"]  # n_rollouts 0: the one-shot protocol only
    assert "one-shot" in format_table(one_shot_only)


def test_rollouts_noise_fed_back_frames_by_the_models_level_or_the_one_asked_for(tiny_world, tmp_path):
    torch.manual_seed(0)
    cdit = CDiT_models["CDiT-Ti/2"](context_size=4, input_size=16, context_noise_embedding=True)
    for block in cdit.blocks:  # a random model whose output depends on its context
        torch.nn.init.normal_(block.adaLN_modulation[-1].weight, std=0.02)
    torch.nn.init.normal_(cdit.final_layer.linear.weight, std=0.02)
    wm = WorldModel(cdit, TinyAutoencoder(64), device="cpu", rollout_context_noise=0.3)
    common = dict(data=DataSource.from_options(tiny_world), progress=False)
    runs = {}
    for asked in (None, 0.0):
        settings = EvalSettings(horizons=(1,), n_one_shot=2, n_rollouts=2, rollout_steps=3, steps=2, batch_size=2,
                                feedback_modes=("latent",), context_noise=asked)
        runs[asked] = evaluate(wm, settings=settings, out_dir=tmp_path / str(asked), **common)
    noised, clean = (runs[a]["rollouts"][0] for a in (None, 0.0))
    assert noised["context_noise"] == 0.3 and clean["context_noise"] == 0.0
    assert noised["per_step"]["model_psnr"][0] == pytest.approx(clean["per_step"]["model_psnr"][0])  # true context
    assert noised["per_step"]["model_psnr"][1:] != clean["per_step"]["model_psnr"][1:]
    assert "noised by std 0.3" in format_table(runs[None]) and "noised" not in format_table(runs[0.0])


@pytest.mark.slow  # over 10 s on the 2-core CPU
def test_perceptual_distances_and_fid_are_reported_when_present_and_skipped_with_the_reason_when_not(
        tiny_world, tmp_path, monkeypatch, live_inception):
    from nwm.metrics import perceptual
    # LPIPS from a random-weight file of the official layout; DreamSim absent here (package or weights)
    from nwm.metrics.lpips import TAP_CHANNELS, _alexnet_features
    weights = tmp_path / "alexnet_lpips.pt"
    torch.manual_seed(1)
    state = {f"features.{k}": v for k, v in _alexnet_features().state_dict().items()}
    state.update({f"lin{i}.model.1.weight": torch.rand(1, c, 1, 1) for i, c in enumerate(TAP_CHANNELS)})
    torch.save(state, weights)
    monkeypatch.setitem(perceptual.LOADERS, "lpips", lambda: perceptual.load_lpips(weights))
    monkeypatch.setitem(perceptual.LOADERS, "dreamsim", lambda: perceptual.load_dreamsim(tmp_path / "no-dreamsim"))
    import nwm.evaluate as E
    monkeypatch.setattr(E, "load_fid_network", live_inception)  # random weights of the official layout
    torch.manual_seed(0)
    wm = WorldModel(CDiT_models["CDiT-Ti/2"](context_size=4, input_size=16), TinyAutoencoder(64), device="cpu")
    settings = EvalSettings(horizons=(1,), shuffle_horizon=1, n_one_shot=4, n_rollouts=2, rollout_steps=2, steps=2,
                            batch_size=4, feedback_modes=("latent",))
    results = evaluate(wm, DataSource.from_options(tiny_world), settings=settings, progress=False)
    k1 = results["one_shot"]["k1"]
    assert {"model_lpips", "copy_lpips", "mean_lpips", "ae_lpips"} <= set(k1) and "model_dreamsim" not in k1
    assert k1["copy_lpips"] < k1["mean_lpips"]  # the frame before the target is perceptually nearer than the mean
    assert len(results["rollouts"][0]["per_step"]["model_lpips"]) == 2
    assert "dreamsim" in results["skipped_metrics"] and not {"lpips", "fid"} & set(results["skipped_metrics"])
    assert k1["model_fid"] > 0 and k1["ae_fid"] > 0
    assert len(results["rollouts"][0]["per_step"]["model_fid"]) == 2
    table = format_table(results)
    assert "lpips (lower is better)" in table and "dreamsim skipped" in table


@pytest.fixture(scope="module")
def test_poses(tiny_world):
    split = TrajectorySplit.open(tiny_world, tiny_world / "splits/test", data_config=tiny_world / "data_config.yaml")
    return [(name, split.poses[name][t]) for name in split.names for t in (5, 20, 35)]


def one_wall_map() -> WorldMap:
    """10 m x 10 m with one solid wall along x = 5 (faces at 4.9 and 5.1)."""
    return WorldMap("wall", "rooms", 0, (0, 0, 10, 10), [(4.9, 0, 4.9, 10), (5.1, 10, 5.1, 0)], [0, 1],
                    solids=[(4.9, 0, 5.1, 10)])


def test_reachable_rejects_poses_in_a_wall_or_across_one():
    poses = np.array([[4.5, 6.0, 0.0], [6.0, 5.0, 0.0], [5.0, 5.0, 0.0], [4.7, 5.0, 0.0]])
    assert reachable(one_wall_map(), (4.0, 5.0, 0.0), poses).tolist() == [True, False, False, False]


def test_hard_candidates_are_reachable_views_of_the_same_room_and_the_truth_comes_first(tiny_world, test_poses):
    oracle = Oracle(tiny_world, 64)
    for i, (name, target) in enumerate(test_poses):
        cands = oracle.hard_candidates(name, target, np.random.default_rng(i))
        world_map = oracle.world_map(name)
        assert np.allclose(cands[0], target) and 2 <= len(cands) <= HARD_CANDIDATES
        others = cands[1:]
        distance = np.linalg.norm(others[:, :2] - target[:2], axis=1)
        turn = np.abs(np.angle(np.exp(1j * (others[:, 2] - target[2]))))
        assert (distance <= HARD_DISTANCE[1] + 1e-9).all() and ((distance > 0.2) | (turn > np.radians(9))).all()
        assert world_map.is_free(others[:, :2], ROBOT_RADIUS).all()
        # an independent check of every segment from the truth: dense points, none in a solid or a pillar
        along = target[:2] + np.linspace(0, 1, 200)[None, :, None] * (others[:, None, :2] - target[:2])
        assert world_map.is_free(along, 0.0).all()


def test_ties_break_at_random_and_a_sharp_render_of_the_truth_always_wins(tiny_world, test_poses):
    picks = {nearest(torch.ones(12), np.random.default_rng(s)) for s in range(40)}
    assert len(picks) > 3 and nearest(torch.ones(12)) == 0
    oracle = Oracle(tiny_world, 64)
    name, target = test_poses[0]
    same = oracle.views(name, target[None]).expand(HARD_CANDIDATES, -1, -1, -1)  # every candidate view alike
    constant = torch.zeros(1, 3, 64, 64)
    assert not all(oracle.hits(constant, same, np.random.default_rng(s)) for s in range(20))
    for i, (name, target) in enumerate(test_poses):
        views = oracle.views(name, oracle.hard_candidates(name, target, np.random.default_rng(i)))
        assert oracle.hits(oracle.views(name, target[None]), views, np.random.default_rng(i))


def test_blur_null_is_blurrier_than_the_truth(tiny_world, test_poses):
    from nwm.metrics.image import sharpness_ratio
    oracle = Oracle(tiny_world, 64)
    truth = torch.cat([oracle.views(name, target[None]) for name, target in test_poses])
    blur = torch.stack([oracle.blur_null(name, target, np.random.default_rng(i))
                        for i, (name, target) in enumerate(test_poses)])
    assert float(sharpness_ratio(blur, truth).median()) < 0.9


@pytest.fixture(scope="module")
def tiny_results(tiny_world, tmp_path_factory):
    torch.manual_seed(0)
    wm = WorldModel(CDiT_models["CDiT-Ti/2"](context_size=4, input_size=16), TinyAutoencoder(64), device="cpu")
    weights = tmp_path_factory.mktemp("weights") / "world_model.pt"
    torch.save(wm.cdit.state_dict(), weights)
    settings = EvalSettings(horizons=(1, 4), shuffle_horizon=4, n_one_shot=5, n_rollouts=2, rollout_steps=2,
                            steps=2, batch_size=3, feedback_modes=("latent",), official_n=2,
                            official_sampler=("ddpm", 3), perceptual=(), fid=False)
    results = evaluate(wm, DataSource.from_options(tiny_world), settings=settings, progress=False,
                       weights={"world_model": weights})
    return results, weights


def test_every_source_is_scored_by_every_metric_and_blur_loses_sharpness(tiny_results):
    results, _ = tiny_results
    for key in ("k1", "k4"):
        r = results["one_shot"][key]
        for source in ("model", "copy", "mean", "blur", "shuffled", "ae"):
            assert {f"{source}_{m}" for m in ("psnr", "ssim", "hit", "hard_hit", "sharpness")} <= set(r)
        assert r["official_n"] == 2 and {"official_psnr", "official_hard_hit", "official_sharpness"} <= set(r)
        assert r["coarse_chance"] == pytest.approx(1 / 9) and 1 / HARD_CANDIDATES <= r["hard_chance"] <= 0.5
        assert r["blur_sharpness"] < 1.0 and r["blur_sharpness"] < r["copy_sharpness"]
        assert r["mean_sharpness"] < r["copy_sharpness"]
        diffs = r["differences"]
        assert set(diffs) == {"model-copy", "model-mean", "model-blur", "model-shuffled", "official-model"}
        assert diffs["model-copy"]["psnr"]["n"] == 5 and diffs["official-model"]["psnr"]["n"] == 2
        d = diffs["model-mean"]["psnr"]
        assert d["mean"] == pytest.approx(r["model_psnr"] - r["mean_psnr"]) and d["lo"] < d["mean"] < d["hi"]
    ro = results["rollouts"][0]
    assert len(ro["per_step"]["blur_sharpness"]) == 2 and len(ro["differences"]["model-mean"]["psnr"]) == 2


def test_the_table_states_the_world_the_nulls_and_the_error_bars(tiny_results):
    table = format_table(tiny_results[0])
    print(table)
    assert "the test maps (dataset seed 0)" in table and "commit" in table
    for text in ("blur null", "shuffled actions", "official sampler ddpm3 on the first 2", "chance", " ± ",
                 "model - mean frame: PSNR", "retrieval coarse / hard", "sharpness"):
        assert text in table


def test_provenance_names_the_weights_commit_world_and_command(tiny_results, tiny_world, tmp_path):
    results, weights = tiny_results
    prov = results["provenance"]
    assert prov["weights"]["world_model"]["sha256"] == hashlib.sha256(weights.read_bytes()).hexdigest()
    head = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True).stdout.strip()
    assert prov["git"]["commit"] == head and isinstance(prov["git"]["dirty"], bool)
    assert prov["dataset"]["dataset_seed"] == 0 and prov["dataset"]["world"] == "test"
    assert {"command", "torch", "machine"} <= set(prov)
    from nwm.worlds.dataset import make_dataset
    make_dataset(tmp_path / "validation", n_maps=1, n_test_maps=1, trajectories_per_map=1, steps=20, seed=7,
                 split="test", supersample=1, progress=False)
    assert world_of(tmp_path / "validation")["world"] == "validation"
    assert world_of(tmp_path / "validation")["map_seeds"] == {"test": [1_070_000]}
    assert world_of(tmp_path / "nowhere")["world"] is None
    assert provenance({}, tmp_path / "nowhere")["weights"] == {}


def test_eval_cli_names_the_shipped_models_files_as_the_manifest_does():
    from nwm.checkpoints import default_shipped, resolve_shipped
    from nwm.evaluate_cli import weight_files
    from nwm.evaluation.provenance import file_digests
    entry = resolve_shipped(default_shipped())
    files = weight_files(argparse.Namespace(checkpoint=None, model=None))
    assert set(files) == set(entry["components"])
    for role, path in files.items():
        assert file_digests(path)["sha256"] == entry["components"][role]["sha256"]


def test_cli_eval_records_the_sha256_of_the_checkpoint_and_its_autoencoder(tiny_world, tmp_path, capsys):
    import json
    from nwm.checkpoints import save_checkpoint
    from nwm.cli import main
    from nwm.train.world_model import checkpoint_config
    torch.manual_seed(0)
    ae = TinyAutoencoder(64)
    save_checkpoint(tmp_path / "ae.pt", model=ae.state_dict(), config={"autoencoder": ae.config()})
    cdit = CDiT_models["CDiT-Ti/2"](context_size=4, input_size=16)
    config = checkpoint_config({"model": {"name": "CDiT-Ti/2", "latent_size": 16},
                                "data": {"context_size": 4, "image_size": 64}, "train": {}}, ae.config(), "ae.pt")
    config["metric_waypoint_spacing"] = 0.25  # (the relative "ae.pt" lies beside the checkpoint)
    save_checkpoint(tmp_path / "wm.pt", model=cdit.state_dict(), ema=cdit.state_dict(), config=config)
    assert main(["eval", "--checkpoint", str(tmp_path / "wm.pt"), "--device", "cpu", "--sampler-steps", "2",
                 "--data", str(tiny_world), "--out", str(tmp_path / "eval"), "--n", "500", "--n-rollouts", "1",
                 "--horizons", "1", "--rollout-steps", "2", "--feedback", "latent", "--official-sampler-n", "0"]) == 0
    out = capsys.readouterr().out
    assert "the test maps (dataset seed 0)" in out
    # more asked for than the split holds (2 trajectories of 40 frames: a window every 8): said, and recorded
    assert "--n 500: scored 10, as the test split (2 trajectories) holds 10 windows of 4 context and 1 future" in out
    scored = json.loads((tmp_path / "eval" / "eval.json").read_text())
    assert scored["one_shot"]["examples"]["requested"] == 500 and scored["one_shot"]["examples"]["scored"] == 10
    weights = scored["provenance"]["weights"]
    for role, name in (("world_model", "wm.pt"), ("autoencoder", "ae.pt")):
        assert weights[role]["sha256"] == hashlib.sha256((tmp_path / name).read_bytes()).hexdigest()
