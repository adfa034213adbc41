"""The goal distance, a learned planning energy: its pairs say the truth, it trains, and energies use it."""
import json

import numpy as np
import pytest
import torch

from nwm.checkpoints import CheckpointError, load_checkpoint, load_goal_distance
from nwm.data import actions as A
from nwm.models.goal_distance import GoalDistance, pose_target
from nwm.train.common import read_jsonl


@pytest.fixture(scope="module")
def tiny_world(tmp_path_factory):
    from nwm.worlds.dataset import make_dataset
    out = tmp_path_factory.mktemp("world")
    make_dataset(out, n_maps=1, n_test_maps=1, trajectories_per_map=2, steps=40, supersample=1, progress=False)
    return out


@pytest.fixture(scope="module")
def tiny_autoencoder(tmp_path_factory):
    from nwm.checkpoints import save_checkpoint
    from nwm.models.autoencoder import TinyAutoencoder
    torch.manual_seed(0)
    ae = TinyAutoencoder(64, (8, 16, 32), 4)
    path = tmp_path_factory.mktemp("ae") / "autoencoder.pt"
    save_checkpoint(path, model=ae.state_dict(), ema=ae.state_dict(), config={"autoencoder": ae.config()})
    return path


def _config(world, runs, autoencoder, steps=30):
    return {"run_name": "gd", "results_dir": str(runs), "autoencoder": str(autoencoder),
            "data": {"root": str(world), "train_split": str(world / "splits/train"),
                     "test_split": str(world / "splits/test"), "data_config": str(world / "data_config.yaml"),
                     "image_size": 64},
            "pairs": {"train": 96, "test": 48, "goal_offset": 4, "radius": 1.0},
            "model": {"width": 16, "hidden": 32},
            "train": {"batch_size": 16, "lr": 1e-3, "total_steps": steps, "warmup": 1, "log_every": 10,
                      "val_every": 10, "ckpt_every": 10, "threads": 1}}


def test_the_model_reads_two_latents_as_the_goals_pose_and_its_distance_is_that_poses_length():
    torch.manual_seed(0)
    model = GoalDistance(4, 16, width=16, hidden=32).eval()
    candidates, goal = torch.randn(5, 4, 16, 16), torch.randn(1, 4, 16, 16)
    out = model(candidates, goal)
    assert out.shape == (5, 4)
    torch.testing.assert_close(model.distance(candidates, goal), out[:, :2].norm(dim=1))
    assert pose_target(torch.tensor([[1.0, -2.0, np.pi / 2]]))[0].tolist() == pytest.approx([1.0, -2.0, 1.0, 0.0], abs=1e-6)
    with pytest.raises(ValueError, match="multiple of 8"):
        GoalDistance(4, 12)


def test_pairs_are_free_poses_of_the_splits_own_maps_with_the_goals_pose_in_the_candidates_frame(tiny_world):
    from nwm.data.source import DataSource
    from nwm.train.goal_distance import PairsConfig, draw_pairs
    from nwm.worlds.dataset import DatasetTruth
    split = DataSource.from_options(tiny_world).open_split("train", progress=False)
    truth = DatasetTruth(tiny_world)
    pairs = PairsConfig(goal_offset=4, radius=1.0, on_trajectory=0.5, clearance=0.2)
    drawn = draw_pairs(split, truth, pairs, 300, seed=3)
    assert len(drawn["candidate"]) == len(drawn["goal"]) == 300
    world_map = truth.world_map(split.names[0])  # the tiny world's one training map
    assert set(drawn["map"]) == {world_map.name}
    assert world_map.is_free(drawn["candidate"][:, :2], 0.2).all()
    recorded = {tuple(p) for name in split.names for p in split.poses[name]}
    assert all(tuple(g) in recorded for g in drawn["goal"])  # every goal is a recorded pose
    gap = np.linalg.norm(drawn["candidate"][:, :2] - drawn["goal"][:, :2], axis=1)
    assert gap.max() <= 1.0 + 4 * 0.3  # near the goal: the disc, or a recorded pose up to 4 frames away
    again = draw_pairs(split, truth, pairs, 300, seed=3)
    np.testing.assert_array_equal(again["candidate"], drawn["candidate"])  # seeded
    assert not np.array_equal(draw_pairs(split, truth, pairs, 300, seed=4)["candidate"], drawn["candidate"])


def test_extra_maps_are_train_seed_maps_of_their_own_block_whose_goals_are_free_poses(tiny_world):
    from nwm.data.source import DataSource
    from nwm.train.goal_distance import PairsConfig, draw_pairs, pair_maps
    from nwm.worlds import TRAIN_SEEDS
    from nwm.worlds.dataset import DatasetTruth
    split = DataSource.from_options(tiny_world).open_split("train", progress=False)
    truth = DatasetTruth(tiny_world)
    pairs = PairsConfig(goal_offset=4, extra_maps=3, extra_map_seed=3, extra_share=0.5)
    maps = pair_maps(split, truth, pairs)
    own = truth.world_map(split.names[0]).name
    extra = {k: m for k, m in maps.items() if k != own}
    assert len(extra) == 3 and all(m.seed in TRAIN_SEEDS and m.seed >= 30_000 for m in extra.values())
    drawn = draw_pairs(split, truth, pairs, 2000, seed=0, extra=extra)
    in_extra = np.isin(drawn["map"], list(extra))
    assert 0.25 < in_extra.mean() < 0.75  # about extra_share of the chunks
    for name, world_map in extra.items():
        rows = drawn["map"] == name
        assert world_map.is_free(drawn["goal"][rows, :2], 2 * pairs.clearance).all()
        assert world_map.is_free(drawn["candidate"][rows, :2], pairs.clearance).all()


@pytest.mark.slow
def test_it_trains_logs_the_test_maps_spearman_and_loads_as_an_energy(tiny_world, tiny_autoencoder, tmp_path):
    from nwm.planning.energy import make_similarity
    from nwm.train.goal_distance import train
    latest = train(_config(tiny_world, tmp_path, tiny_autoencoder), progress=False)
    log = read_jsonl(tmp_path / "gd" / "log.jsonl")
    assert [r["step"] for r in log if "test_distance_spearman" in r] == [10, 20, 30]
    assert log[-1]["loss"] < log[0]["loss"]  # it learns something on 96 pairs
    assert (tmp_path / "gd" / "pairs_train.pt").is_file()  # cached: a resumed run renders nothing
    model, config = load_goal_distance(latest)
    assert config["goal_distance"] == {"latent_channels": 4, "latent_size": 16, "width": 16, "hidden": 32}
    assert len(config["autoencoder_sha256"]) == 64
    similarity = make_similarity("goal_distance", weights=latest)
    pred, goal = torch.randn(3, 4, 16, 16), torch.randn(1, 4, 16, 16)
    torch.testing.assert_close(similarity(pred, goal), -model.distance(pred, goal))
    with pytest.raises(ValueError, match="another autoencoder's latents"):
        similarity(torch.randn(3, 4, 32, 32), torch.randn(1, 4, 32, 32))
    with pytest.raises(CheckpointError, match="not a goal-distance checkpoint"):
        load_goal_distance(tiny_autoencoder)
    # shipped beside the model whose latents it reads, and refused beside another
    from nwm.checkpoints import sha256
    from nwm.train.ship import ship_goal_distance
    manifest = tmp_path / "checkpoints" / "manifest.json"
    (manifest.parent / "tiny").mkdir(parents=True)
    entry = lambda ae_sha: {"models": {"tiny": {"components": {"autoencoder": {"sha256": ae_sha}}}}}
    manifest.write_text(json.dumps(entry(sha256(tiny_autoencoder))))
    shipped = ship_goal_distance("tiny", checkpoint=latest, manifest=manifest)["components"]["goal_distance"]
    assert shipped["file"] == "tiny/goal_distance.pt" and shipped["sha256"] == sha256(manifest.parent / shipped["file"])
    assert json.loads(manifest.read_text())["models"]["tiny"]["components"]["goal_distance"] == shipped
    torch.testing.assert_close(load_goal_distance(manifest.parent / shipped["file"])[0].distance(pred, goal),
                               model.distance(pred, goal))
    manifest.write_text(json.dumps(entry("0" * 64)))
    with pytest.raises(CheckpointError, match="another autoencoder"):
        ship_goal_distance("tiny", checkpoint=latest, manifest=manifest)


def test_encoded_pairs_hold_each_rows_own_views_and_the_goal_in_the_candidates_frame(tiny_world, tiny_autoencoder):
    from nwm.checkpoints import load_autoencoder
    from nwm.data.source import DataSource
    from nwm.data.transforms import images_to_tensor
    from nwm.train.goal_distance import PairsConfig, draw_pairs, encode_pairs, pair_maps
    from nwm.worlds import render
    from nwm.worlds.dataset import DatasetTruth
    split = DataSource.from_options(tiny_world).open_split("train", progress=False)
    truth, (ae, _) = DatasetTruth(tiny_world), load_autoencoder(tiny_autoencoder)
    pairs = PairsConfig(goal_offset=4, radius=1.0, extra_maps=1)
    encoded = encode_pairs(split, truth, ae, pairs, 520, seed=5)
    maps = pair_maps(split, truth, pairs)
    own = truth.world_map(split.names[0]).name
    drawn = draw_pairs(split, truth, pairs, 520, seed=5, extra={k: m for k, m in maps.items() if k != own})
    assert len(set(drawn["map"])) == 2  # chunks of two maps, interleaved, rendered per map
    for row in (0, 300, 519):
        for key in ("candidate", "goal"):
            frame = render(maps[drawn["map"][row]], drawn[key][row:row + 1], size=64, **truth.render_settings)
            torch.testing.assert_close(encoded[key][row].float(), ae.encode(images_to_tensor(frame))[0],
                                       atol=2e-3, rtol=0)
    composed = A.compose(drawn["candidate"], encoded["relative"].double().numpy())
    np.testing.assert_allclose(composed[:, :2], drawn["goal"][:, :2], atol=1e-4)


def test_the_similarity_without_its_weights_says_what_to_run(tmp_path):
    from nwm.planning.energy import make_similarity
    with pytest.raises(FileNotFoundError, match="nwm train goal-distance"):
        make_similarity("goal_distance", weights=tmp_path / "absent.pt")
