"""`nwm eval` protocols on a tiny embedded-world dataset."""
import numpy as np
import pytest
import torch

from nwm.data.datasets import TrajectorySplit
from nwm.data.transforms import images_to_tensor
from nwm.evaluate import EvalSettings, Retrieval, evaluate, format_table
from nwm.models.autoencoder import TinyAutoencoder
from nwm.models.cdit import CDiT_models
from nwm.world_model import WorldModel


@pytest.fixture(scope="module")
def tiny_world(tmp_path_factory):
    from nwm.worlds.dataset import make_dataset
    out = tmp_path_factory.mktemp("world")
    make_dataset(out, n_maps=1, n_test_maps=1, trajectories_per_map=2, steps=40, supersample=2, progress=False)
    return out


def test_retrieval_finds_the_truth_and_rejects_the_context_view(tiny_world):
    split = TrajectorySplit.open(tiny_world, tiny_world / "splits/test", data_config=tiny_world / "data_config.yaml")
    retrieval = Retrieval(tiny_world, 64)
    name = split.names[0]
    poses = split.poses[name]
    target, context, other = poses[20], poses[12], poses[30]
    cands = retrieval.candidate_poses(target, context, other)
    assert cands.shape == (9, 3) and np.allclose(cands[0], target) and np.allclose(cands[7], context)
    truth = retrieval.views(name, target[None])
    assert retrieval.hits(truth, [name], cands[None]).tolist() == [True]
    wrong = retrieval.views(name, context[None])
    assert retrieval.hits(wrong, [name], cands[None]).tolist() == [False]
    # the stored frame (JPEG) of a pose is nearest to the render of that pose
    stored = images_to_tensor(split.frames.frames(name, [20]))
    assert retrieval.hits(stored, [name], cands[None]).tolist() == [True]


def test_evaluate_reports_every_protocol_and_correct_baselines(tiny_world, tmp_path):
    torch.manual_seed(0)
    wm = WorldModel(CDiT_models["CDiT-Ti/2"](context_size=4, input_size=16), TinyAutoencoder(64), device="cpu")
    settings = EvalSettings(horizons=(1, 4), shuffle_horizon=4, n_one_shot=6, n_rollouts=3, rollout_steps=4,
                            steps=2, batch_size=4, feedback_modes=("latent", "decode"), rollout_blocks=(1, 2))
    results = evaluate(wm, dataset_dir=tiny_world, test_split=tiny_world / "splits/test",
                       train_split=tiny_world / "splits/train", data_config=tiny_world / "data_config.yaml",
                       settings=settings, out_dir=tmp_path, progress=False)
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
    common = dict(test_split=validation / "splits/test", train_split=tiny_world / "splits/train",
                  data_config=validation / "data_config.yaml", settings=settings, progress=False)
    results = evaluate(wm, dataset_dir=validation, train_dataset_dir=tiny_world,
                       train_data_config=tiny_world / "data_config.yaml", **common)
    assert results["mean_frame_dataset"] == str(tiny_world) and results["dataset"] == str(validation)
    with pytest.raises(FileNotFoundError):  # else the training trajectories are looked for in the validation world
        evaluate(wm, dataset_dir=validation, **common)


def test_rollouts_noise_fed_back_frames_by_the_models_level_or_the_one_asked_for(tiny_world, tmp_path):
    torch.manual_seed(0)
    cdit = CDiT_models["CDiT-Ti/2"](context_size=4, input_size=16, context_noise_embedding=True)
    for block in cdit.blocks:  # a random model whose output depends on its context
        torch.nn.init.normal_(block.adaLN_modulation[-1].weight, std=0.02)
    torch.nn.init.normal_(cdit.final_layer.linear.weight, std=0.02)
    wm = WorldModel(cdit, TinyAutoencoder(64), device="cpu", rollout_context_noise=0.3)
    common = dict(dataset_dir=tiny_world, test_split=tiny_world / "splits/test",
                  train_split=tiny_world / "splits/train", data_config=tiny_world / "data_config.yaml",
                  progress=False)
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
    results = evaluate(wm, dataset_dir=tiny_world, test_split=tiny_world / "splits/test",
                       train_split=tiny_world / "splits/train", data_config=tiny_world / "data_config.yaml",
                       settings=settings, progress=False)
    k1 = results["one_shot"]["k1"]
    assert {"model_lpips", "copy_lpips", "mean_lpips", "ae_lpips"} <= set(k1) and "model_dreamsim" not in k1
    assert k1["copy_lpips"] < k1["mean_lpips"]  # the frame before the target is perceptually nearer than the mean
    assert len(results["rollouts"][0]["per_step"]["model_lpips"]) == 2
    assert "dreamsim" in results["skipped_metrics"] and not {"lpips", "fid"} & set(results["skipped_metrics"])
    assert k1["model_fid"] > 0 and k1["ae_fid"] > 0
    assert len(results["rollouts"][0]["per_step"]["model_fid"]) == 2
    table = format_table(results)
    assert "lpips (lower is better)" in table and "dreamsim skipped" in table
