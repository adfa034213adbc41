"""Imagined pairs for the goal distance: each candidate's target is the truth, pools are seeded by number, the
ranking loss orders within a pool only, and a trainer learns from whole pools."""
import dataclasses

import numpy as np
import pytest
import torch

from nwm.data import actions as A
from nwm.planning.policy import RandomSmoothPolicy
from nwm.train.imagined_pairs import ImaginedPairsConfig, explored_example, imagine_pairs, imagine_pool, perturb
from nwm.worlds import make_map


@pytest.fixture(scope="module")
def tiny_wm():
    from nwm.models.autoencoder import TinyAutoencoder
    from nwm.models.cdit import CDiT_models
    from nwm.world_model import WorldModel
    torch.manual_seed(0)
    return WorldModel(CDiT_models["CDiT-Ti/2"](context_size=4, input_size=16), TinyAutoencoder(64), device="cpu")


CONFIG = ImaginedPairsConfig(examples=2, test_examples=1, pool=6, perturbed_share=0.5, draws=3, maps=2)


def test_the_kept_stretch_is_the_least_forward_predictable_of_its_draws():
    from nwm.planning.navigation_set import forward_prediction_error
    world_map = make_map("rooms", 30_000)
    path = explored_example(world_map, np.random.default_rng(1), 4, 8, 0.25, draws=5)
    assert path.shape == (12, 3) and world_map.is_free(path[:, :2], 0.1).all()
    error = lambda p: forward_prediction_error(A.to_spacing_units(A.relative_pose(p[3], p[4:]), 0.25))
    from nwm.worlds import explore
    others = explore(world_map, 5, 12, np.random.default_rng(1))  # the same draws
    assert error(path) == pytest.approx(max(error(p) for p in others))


def test_perturbed_candidates_replace_the_pools_tail_and_keep_its_head():
    steps = torch.randn(8, 8, 3)
    moved = perturb(steps, 0.5, torch.Generator().manual_seed(0))
    assert moved.shape == steps.shape
    torch.testing.assert_close(moved[:4], steps[:4])
    assert not torch.allclose(moved[4:], steps[4:])
    torch.testing.assert_close(perturb(steps, 0.0, torch.Generator()), steps)


class Proposes:
    """A policy that proposes the same metric steps (T, 3) for every sample."""

    def __init__(self, steps):
        self.steps = torch.as_tensor(steps, dtype=torch.float32)

    def __call__(self, context_images=None, goal_image=None):
        return lambda n, generator=None: self.steps.expand(n, -1, -1)


def test_each_candidates_target_is_the_goals_pose_in_its_true_final_frame(tiny_wm):
    world_map = make_map("rooms", 30_000)
    path = explored_example(world_map, np.random.default_rng(0), 4, 8, tiny_wm.spacing, draws=2)
    on_path = A.relative_pose(path[3:-1], path[4:])  # (8, 3) the recorded steps from the start to the goal
    exact = dataclasses.replace(CONFIG, perturbed_share=0.0)
    pool = imagine_pool(tiny_wm, Proposes(on_path), world_map, path, {"supersample": 1}, exact, tiny_wm.sampler(), 5)
    assert pool["candidate"].shape == (6, 4, 16, 16) and pool["goal"].shape == (4, 16, 16)
    np.testing.assert_allclose(pool["relative"].numpy(), 0.0, atol=1e-4)  # driven to the goal: it is right there
    still = imagine_pool(tiny_wm, Proposes(np.zeros((8, 3))), world_map, path, {"supersample": 1}, exact,
                         tiny_wm.sampler(), 5)
    goal_from_start = A.relative_pose(path[3], path[-1])  # standing at the start: the goal where the start sees it
    np.testing.assert_allclose(still["relative"].numpy(), np.broadcast_to(goal_from_start, (6, 3)), atol=1e-4)
    policy = RandomSmoothPolicy(tiny_wm.spacing, 8)
    once = imagine_pool(tiny_wm, policy, world_map, path, {"supersample": 1}, CONFIG, tiny_wm.sampler(), seed=5)
    again = imagine_pool(tiny_wm, policy, world_map, path, {"supersample": 1}, CONFIG, tiny_wm.sampler(), seed=5)
    torch.testing.assert_close(again["candidate"], once["candidate"])  # seeded
    torch.testing.assert_close(again["relative"], once["relative"])


def test_pools_depend_on_their_number_only_so_ranges_made_apart_join(tiny_wm):
    maps = [make_map("rooms", 30_000), make_map("yard", 30_001)]
    policy = RandomSmoothPolicy(tiny_wm.spacing, 8)
    whole = imagine_pairs(tiny_wm, policy, maps, {"supersample": 1}, CONFIG, range(3), seed=2, progress=False)
    tail = imagine_pairs(tiny_wm, policy, maps, {"supersample": 1}, CONFIG, range(1, 3), seed=2, progress=False)
    assert whole["pool"].tolist() == [0] * 6 + [1] * 6 + [2] * 6 and tail["pool"].tolist() == [1] * 6 + [2] * 6
    for key in ("candidate", "goal", "relative"):
        torch.testing.assert_close(whole[key][6:], tail[key])
    assert (whole["goal"][:6] == whole["goal"][0]).all()  # one goal per pool


def test_the_ranking_loss_asks_the_nearer_candidate_of_a_pool_to_be_predicted_nearer():
    from nwm.train.goal_distance import pool_ranking_loss
    true = torch.tensor([1.0, 2.0, 3.0, 0.5])
    pools = torch.tensor([0, 0, 0, 1])
    right, wrong = pool_ranking_loss(true, true, pools, 0.1), pool_ranking_loss(-true, true, pools, 0.1)
    assert right < wrong
    # the lone candidate of pool 1 is never compared: moving it changes nothing
    assert pool_ranking_loss(torch.tensor([1.0, 2.0, 3.0, 9.0]), true, pools, 0.1) == right
    assert pool_ranking_loss(true, true, pools, 5.0) == 0  # no pair differs by the margin


@pytest.mark.slow
def test_a_trainer_learns_from_whole_imagined_pools_of_the_shipped_model_and_logs_their_spearman(tmp_path):
    from nwm.train.common import read_jsonl
    from nwm.train.goal_distance import train
    from nwm.worlds.dataset import make_dataset
    world = tmp_path / "world"
    make_dataset(world, n_maps=1, n_test_maps=1, trajectories_per_map=1, steps=20, supersample=1, progress=False)
    config = {"run_name": "gd", "results_dir": str(tmp_path), "autoencoder": "checkpoints/embedded-ti/autoencoder.pt",
              "world_model": "embedded-ti",
              "data": {"root": str(world), "train_split": str(world / "splits/train"),
                       "test_split": str(world / "splits/test"), "data_config": str(world / "data_config.yaml"),
                       "image_size": 64},
              "imagined": {"examples": 4, "test_examples": 2, "pool": 4, "maps": 2},
              "model": {"width": 16, "hidden": 32},
              "train": {"batch_size": 8, "lr": 1e-3, "total_steps": 20, "warmup": 1, "log_every": 10,
                        "val_every": 10, "ckpt_every": 10, "threads": 1, "latent_noise": 0.0, "rank_weight": 1.0}}
    train(config, progress=False)
    log = read_jsonl(tmp_path / "gd" / "log.jsonl")
    scored = [r for r in log if "test_pool_spearman" in r]
    assert [r["step"] for r in scored] == [10, 20]
    assert all(-1 <= r["test_pool_spearman"] <= 1 and "test_pool_spearman_latent_mse" in r for r in scored)
    assert all("ranking" in r and "regression" in r for r in log if "loss" in r)
    pairs = torch.load(tmp_path / "gd" / "imagined_train.pt", weights_only=True)["contents"]
    assert pairs["candidate"].shape == (16, 4, 16, 16)
    assert pairs["pool"].tolist() == [0] * 4 + [1] * 4 + [2] * 4 + [3] * 4
    config["autoencoder"] = str(tmp_path / "other.pt")
    (tmp_path / "other.pt").write_bytes(b"not the model's autoencoder")
    with pytest.raises(ValueError, match="must read the latents that model imagines"):
        train(config, progress=False)
