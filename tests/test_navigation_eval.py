"""The planning protocol (paper Table 2 + Table 3) on a tiny world, and `nwm plan` / `nwm rank` /
`nwm eval --planning` / `nwm train policy` end to end, with a random tiny world model."""
import json

import numpy as np
import pytest
import torch
import yaml

from nwm.checkpoints import load_checkpoint, save_checkpoint
from nwm.cli import main
from nwm.data.datasets import TrajectorySplit
from nwm.models.autoencoder import TinyAutoencoder
from nwm.models.cdit import CDiT_models
from nwm.planning.navigation_eval import (NavigationSettings, evaluate_navigation, forward_baseline,
                                          format_navigation_table, trajectory_errors)
from nwm.planning.policy import NoMaDPolicy, RandomSmoothPolicy, load_policy
from nwm.train.common import read_jsonl
from nwm.train.world_model import checkpoint_config
from nwm.world_model import WorldModel

REPO_CONFIG = "configs/embedded_nomad.yaml"
FAST = ["--device", "cpu", "--sampler-steps", "2"]


@pytest.fixture(scope="module")
def tiny_world(tmp_path_factory):
    from nwm.worlds.dataset import make_dataset
    out = tmp_path_factory.mktemp("world")
    make_dataset(out, n_maps=1, n_test_maps=1, trajectories_per_map=2, steps=30, supersample=1, progress=False)
    return out


@pytest.fixture(scope="module")
def tiny_checkpoint(tmp_path_factory):
    """A random CDiT-Ti/2 on 16x16 latents + TinyAutoencoder(64), saved as the trainer saves them."""
    out = tmp_path_factory.mktemp("ckpt")
    torch.manual_seed(0)
    ae = TinyAutoencoder(64)
    save_checkpoint(out / "ae.pt", model=ae.state_dict(), config={"autoencoder": ae.config()})
    cdit = CDiT_models["CDiT-Ti/2"](context_size=4, input_size=16)
    for block in cdit.blocks:  # non-zero adaLN so that actions change the prediction
        torch.nn.init.normal_(block.adaLN_modulation[-1].weight, std=0.02)
    torch.nn.init.normal_(cdit.final_layer.linear.weight, std=0.02)
    config = checkpoint_config({"model": {"name": "CDiT-Ti/2", "latent_size": 16},
                                "data": {"context_size": 4, "image_size": 64}, "train": {}},
                               ae.config(), str(out / "ae.pt"))
    config["metric_waypoint_spacing"] = 0.25
    save_checkpoint(out / "wm.pt", model=cdit.state_dict(), ema=cdit.state_dict(), config=config)
    return out / "wm.pt"


@pytest.fixture(scope="module")
def results(tiny_world, tiny_checkpoint):
    wm = WorldModel.from_checkpoint(tiny_checkpoint, device="cpu")
    split = TrajectorySplit.open(tiny_world, tiny_world / "splits" / "test", data_config=tiny_world / "data_config.yaml",
                                 image_size=64, preload=True, progress=False)
    settings = NavigationSettings(n=2, steps=2, sample_counts=(2, 3), cem=dict(n_candidates=2, topk=1, repeats=1))
    return evaluate_navigation(wm, split, RandomSmoothPolicy(split.spacing), settings, progress=False)


def test_table_has_every_method_row_and_metric(results):
    assert list(results["methods"]) == ["forward", "policy", "nwm_policy_x2", "nwm_policy_x3", "nwm_cem"]
    for row in results["methods"].values():
        for metric in ("ate", "rpe", "pos_diff", "yaw_diff"):
            assert np.isfinite(row[metric]["mean"]) and row[metric]["se"] >= 0
    assert results["n"] == 2 and len(results["examples"]) == 2
    assert results["policy"]["fallback"] and results["warnings"]  # the goal-blind fallback is flagged
    table = format_navigation_table(results)
    for label in ("Forward", "x2", "x3", "NWM CEM (N=2", "WARNING", "forward_first", "Rel. du"):
        assert label in table
    json.dumps(results)  # all plain


def test_ground_truth_scored_against_itself_is_zero(results):
    gt = np.stack([ex["gt"] for ex in results["examples"]])
    for name, values in trajectory_errors(gt, gt).items():
        assert np.allclose(values, 0.0), name


def test_forward_baseline_matches_a_hand_computation(results):
    for ex in results["examples"]:
        xy = np.asarray(ex["gt"])[:, :2]
        ahead = np.stack([np.arange(1, 9), np.zeros(8)], 1)  # 1 spacing unit per frame, straight on
        by_hand = np.sqrt(np.mean(np.sum((ahead - xy) ** 2, axis=1)))
        assert ex["errors"]["forward"]["ate"] == pytest.approx(by_hand, abs=1e-9)
        np.testing.assert_allclose(ex["preds"]["forward"], forward_baseline(8, 1.0))
    mean = np.mean([ex["errors"]["forward"]["ate"] for ex in results["examples"]])
    assert results["methods"]["forward"]["ate"]["mean"] == pytest.approx(mean)


def test_hard_constraints_are_satisfied_in_every_example(results):
    assert list(results["constraints"]) == ["forward_first", "left_right_first", "straight_then_forward"]
    for row in results["constraints"].values():
        assert row["satisfied"] and row["satisfied_fraction"] == 1.0
        assert np.isfinite(row["rel_du"]["mean"]) and np.isfinite(row["rel_dphi"]["mean"])


ORACLE_ROWS = ["oracle_wm_policy_x2", "oracle_wm_policy_x3", "oracle_wm_cem",
               "pose_oracle_policy_x2", "pose_oracle_policy_x3", "pose_oracle_cem"]


def test_oracle_rows_exist_on_the_embedded_world_and_print(results):
    assert results["oracle"] == {"available": True, "reason": None}
    assert list(results["oracle_methods"]) == ORACLE_ROWS
    assert list(results["decomposition"]) == ["policy_x2", "policy_x3", "cem"]
    table = format_navigation_table(results)
    for label in ("Oracle WM + random-smooth", "Pose oracle CEM (N=2", "Spearman", "image energy", "world model"):
        assert label in table
    for ex in results["examples"]:
        assert set(ORACLE_ROWS) <= set(ex["preds"]) and set(ORACLE_ROWS) <= set(ex["errors"])


def test_pose_oracle_ranks_by_the_true_final_pose(results):
    # x2 ranks the pool whose first sample is the policy row: picking the nearest final pose can only help
    for ex in results["examples"]:
        assert ex["errors"]["pose_oracle_policy_x2"]["pos_diff"] <= ex["errors"]["policy"]["pos_diff"] + 1e-9
    for key in ("pose_oracle_policy_x2", "pose_oracle_policy_x3", "pose_oracle_cem"):
        assert results["oracle_methods"][key]["energy_spearman"]["mean"] == pytest.approx(1.0)


def test_paired_differences_match_a_hand_computation(results):
    rows = {**results["methods"], **results["oracle_methods"]}
    per = lambda key, metric: np.array([ex["errors"][key][metric] for ex in results["examples"]])
    for key, row in rows.items():
        for metric in ("ate", "pos_diff"):
            d = per(key, metric) - per("policy", metric)
            assert row["vs_policy"][metric]["mean"] == pytest.approx(d.mean())
            assert row["vs_policy"][metric]["se"] == pytest.approx(d.std(ddof=1) / np.sqrt(len(d)))
        if "energy_spearman" in row:
            assert -1 <= row["energy_spearman"]["mean"] <= 1
    assert rows["policy"]["vs_policy"]["ate"] == {"mean": 0.0, "se": 0.0}
    lost = results["decomposition"]["cem"]["lost_to_world_model"]["ate"]
    d = per("nwm_cem", "ate") - per("oracle_wm_cem", "ate")
    assert lost["mean"] == pytest.approx(d.mean()) and lost["se"] == pytest.approx(d.std(ddof=1) / np.sqrt(2))


def test_oracle_rows_absent_with_the_reason_when_off(tiny_world, tiny_checkpoint):
    wm = WorldModel.from_checkpoint(tiny_checkpoint, device="cpu")
    split = TrajectorySplit.open(tiny_world, tiny_world / "splits" / "test", data_config=tiny_world / "data_config.yaml",
                                 image_size=64, preload=True, progress=False)
    settings = NavigationSettings(n=1, steps=2, sample_counts=(2,), cem=dict(n_candidates=2, topk=1, repeats=1),
                                  constraints=(), oracle_rows=False)
    res = evaluate_navigation(wm, split, RandomSmoothPolicy(split.spacing), settings, progress=False)
    assert res["oracle"] == {"available": False, "reason": "oracle_rows is off"}
    assert res["oracle_methods"] == {} and res["decomposition"] == {}
    assert "no oracle rows: oracle_rows is off" in format_navigation_table(res)


def test_cli_plan_and_rank_end_to_end(tiny_world, tiny_checkpoint, tmp_path, capsys):
    plan_png, rank_png = tmp_path / "plan.png", tmp_path / "rank.png"
    assert main(["plan", "--checkpoint", str(tiny_checkpoint), *FAST, "--family", "rooms", "--seed", "1000000",
                 "--n-candidates", "3", "--topk", "2", "--repeats", "1", "--constraint", "forward_first",
                 "--out", str(plan_png)]) == 0
    out = capsys.readouterr().out
    assert "energy" in out and "feasible: yes" in out and "from the goal pose" in out
    assert plan_png.stat().st_size > 1000
    assert main(["rank", "--checkpoint", str(tiny_checkpoint), *FAST, "--data", str(tiny_world), "--example", "0",
                 "--n", "4", "--out", str(rank_png)]) == 0
    out = capsys.readouterr().out
    from nwm.planning.policy import DEFAULT_NOMAD   # the shipped NoMaD when present, else the flagged fallback
    assert ("policy: NoMaD (tiny, nomad.pt)" in out) if DEFAULT_NOMAD.is_file() else ("FALLBACK" in out)
    assert out.count(" m, ") == 4  # one row per sample, with its distance to the goal
    assert rank_png.stat().st_size > 1000


@pytest.fixture(scope="module")
def trained_policy(tiny_world, tmp_path_factory):
    """`nwm train policy` on the tiny world: 3 steps, then a resumed 4th."""
    runs = tmp_path_factory.mktemp("runs")
    config = yaml.safe_load(open(REPO_CONFIG))
    config["results_dir"] = str(runs)
    config["data"].update(root=str(tiny_world), train_split=str(tiny_world / "splits/train"),
                          test_split=str(tiny_world / "splits/test"), data_config=str(tiny_world / "data_config.yaml"))
    config["train"].update(batch_size=4, total_steps=4, log_every=1, val_every=3, ckpt_every=2)
    path = runs / "nomad.yaml"
    path.write_text(yaml.safe_dump(config))
    assert main(["train", "policy", str(path), "--max-steps", "3"]) == 0
    latest = runs / config["run_name"] / "checkpoints" / "latest.pt"
    assert load_checkpoint(latest)["train_steps"] == 3
    assert main(["train", "policy", str(path)]) == 0  # resumes to total_steps
    return latest


def test_train_policy_logs_resumes_and_loads_as_a_policy(trained_policy):
    ckpt = load_checkpoint(trained_policy)
    assert ckpt["train_steps"] == 4 and set(ckpt) >= {"model", "ema", "opt", "config", "rng"}
    log = read_jsonl(trained_policy.parent.parent / "log.jsonl")
    assert [r["step"] for r in log] == [1, 2, 3, 4]
    assert all(np.isfinite(r["loss"]) for r in log) and "test_loss" in log[2]  # the policy loop scores splits/test
    source = load_policy(trained_policy, spacing=0.25)
    assert isinstance(source, NoMaDPolicy) and not source.fallback
    policy = source(torch.rand(1, 4, 3, 64, 64) * 2 - 1, torch.rand(1, 3, 64, 64) * 2 - 1)
    assert policy(5, torch.Generator().manual_seed(0)).shape == (5, 8, 2)
    with pytest.raises(FileNotFoundError, match="nwm train policy"):
        load_policy(trained_policy.parent / "missing.pt", spacing=0.25)


def test_cli_eval_planning_with_the_trained_policy(tiny_world, tiny_checkpoint, trained_policy, tmp_path, capsys):
    assert main(["eval", "--planning", "--checkpoint", str(tiny_checkpoint), *FAST, "--data", str(tiny_world),
                 "--out", str(tmp_path), "--planning-n", "1", "--sample-counts", "2", "--policy", str(trained_policy),
                 "--cem-n-candidates", "2", "--cem-topk", "1", "--cem-repeats", "1",
                 "--constraint-parameterisation", "per_step"]) == 0
    out = capsys.readouterr().out
    assert "NWM + NoMaD (tiny, latest.pt) x2" in out and "WARNING" not in out
    saved = json.loads((tmp_path / "navigation.json").read_text())
    assert saved["n"] == 1 and not saved["policy"]["fallback"]
    assert saved["settings"]["constraint_cem"]["parameterisation"] == "per_step"
    assert all(row["satisfied"] for row in saved["constraints"].values())
    import hashlib
    scored = saved["provenance"]["weights"]  # what was scored, policy included
    assert scored["policy"]["sha256"] == hashlib.sha256(trained_policy.read_bytes()).hexdigest()
    assert scored["world_model"]["sha256"] == hashlib.sha256(tiny_checkpoint.read_bytes()).hexdigest()


def test_similarity_comparison_is_paired_and_bounded_by_the_oracle(tiny_world, tiny_checkpoint, tmp_path, capsys):
    from nwm.planning.navigation_eval import compare_similarities
    wm = WorldModel.from_checkpoint(tiny_checkpoint, device="cpu")
    split = TrajectorySplit.open(tiny_world, tiny_world / "splits" / "test", data_config=tiny_world / "data_config.yaml",
                                 image_size=64, preload=True, progress=False)
    from nwm.planning.oracle import DatasetOracle
    res = compare_similarities(wm, split, RandomSmoothPolicy(split.spacing), n=2, n_samples=4,
                               sampler=wm.sampler("ddim", 2), oracle=DatasetOracle(tiny_world, wm), progress=False)
    assert {"latent", "latent_shift", "ssim", "psnr"} <= set(res["similarities"]) and res["n"] == 2
    assert set(res["oracle_similarities"]) == set(res["similarities"])  # the true views, the same pools
    oracle, mean = res["pool"]["oracle_pos_diff"]["mean"], res["pool"]["mean_pos_diff"]["mean"]
    for row in [*res["similarities"].values(), *res["oracle_similarities"].values()]:
        # no ranking beats the truly nearest sample
        assert oracle - 1e-9 <= row["pos_diff"]["mean"] and -1 <= row["spearman"]["mean"] <= 1
    assert res["similarities"]["latent"]["ate_vs_latent"] == {"mean": 0.0, "se": 0.0}
    assert oracle <= mean
    without = compare_similarities(wm, split, RandomSmoothPolicy(split.spacing), similarities=("latent",), n=2,
                                   n_samples=4, sampler=wm.sampler("ddim", 2), progress=False)
    assert without["oracle_similarities"] == {} and without["similarities"]["latent"] == res["similarities"]["latent"]
    if "lpips" not in res["similarities"]:
        assert "lpips" in res["skipped"] and "weights" in res["skipped"]["lpips"]
    assert main(["eval", "--planning", "--compare-similarities", "--checkpoint", str(tiny_checkpoint), *FAST,
                 "--data", str(tiny_world), "--out", str(tmp_path), "--planning-n", "1", "--sample-counts", "3"]) == 0
    out = capsys.readouterr().out
    assert "best by final position" in out and "true" in out  # the tiny world's maps are known: oracle rows
    saved = json.loads((tmp_path / "similarities_skip1.json").read_text())
    assert saved["n_samples"] == 3 and saved["oracle_similarities"]
