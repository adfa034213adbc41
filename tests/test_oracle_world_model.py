"""The oracle world model (nwm.planning.oracle): the renderer's true frames behind WorldModel's rollout."""
import numpy as np
import pytest
import torch

from nwm.data import actions as A
from nwm.data.transforms import images_to_tensor
from nwm.models.autoencoder import TinyAutoencoder
from nwm.models.cdit import CDiT_models
from nwm.planning import Energy, rank_policy_samples
from nwm.planning.oracle import DatasetOracle, OracleWorldModel
from nwm.planning.policy import RandomSmoothPolicy
from nwm.world_model import WorldModel
from nwm.worlds import DATASET_SUPERSAMPLE, ROBOT_RADIUS, make_map, render

SPACING = 0.25


@pytest.fixture(scope="module")
def wm():
    torch.manual_seed(0)
    return WorldModel(CDiT_models["CDiT-Ti/2"](context_size=4, input_size=16), TinyAutoencoder(64), device="cpu")


@pytest.fixture(scope="module")
def world():
    world_map = make_map("yard", 1000000)
    start = world_map.sample_free_poses(1, np.random.default_rng(0), clearance=ROBOT_RADIUS + 2.0)[0]
    return world_map, start


def _turning_steps(n=3, t=8):
    g = torch.Generator().manual_seed(1)
    return torch.stack([0.2 + 0.05 * torch.rand(n, t, generator=g), 0.02 * torch.randn(n, t, generator=g),
                        0.15 * torch.randn(n, t, generator=g)], -1)  # metric (dx, dy, dyaw) per step


def test_rollout_frames_are_the_renders_at_the_composed_poses(wm, world):
    world_map, start = world
    oracle = OracleWorldModel(wm, world_map, start)
    steps = _turning_steps()
    rollout = oracle.rollout(None, steps, seed=3)
    rel = A.integrate(torch.zeros(3, 3), steps)
    torch.testing.assert_close(rollout.poses, rel)
    world_poses = A.compose(np.broadcast_to(start, (3, 8, 3)), rel.double().numpy())
    views = images_to_tensor(render(world_map, world_poses.reshape(-1, 3), 64, supersample=DATASET_SUPERSAMPLE))
    torch.testing.assert_close(rollout.latents.flatten(0, 1), wm.encode(views))
    # the AE round trip; decoded in other batch shapes, whose conv kernels may differ by a few float32 ulps (1.2e-5
    # was seen on an AMD EPYC without avx512_bf16)
    torch.testing.assert_close(rollout.frames(oracle).flatten(0, 1), wm.decode(wm.encode(views)), atol=1e-4, rtol=1e-4)
    again = oracle.rollout(None, steps.repeat(2, 1, 1), seed=9)  # no noise: repeats and seeds change nothing
    torch.testing.assert_close(again.latents, rollout.latents.repeat(2, 1, 1, 1, 1))


def test_each_distinct_pose_is_rendered_once(wm, world, monkeypatch):
    oracle = OracleWorldModel(wm, *world)
    rendered, views = [], oracle.views
    monkeypatch.setattr(oracle, "views", lambda poses: rendered.append(len(poses)) or views(poses))
    steps = _turning_steps(2)
    first = oracle.rollout(None, steps.repeat(3, 1, 1))  # three repeats of two candidates
    again = oracle.rollout(None, steps[1:])              # a candidate seen before
    assert rendered == [16]
    torch.testing.assert_close(again.latents[0], first.latents[1])


def test_straight_path_ends_at_the_render_at_start_plus_distance(wm, world):
    world_map, start = world
    oracle = OracleWorldModel(wm, world_map, start)
    steps = torch.tensor([[SPACING, 0.0, 0.0]]).repeat(1, 8, 1)
    last = oracle.rollout(None, steps).latents[0, -1]
    ahead = start + np.array([8 * SPACING * np.cos(start[2]), 8 * SPACING * np.sin(start[2]), 0.0])
    view = images_to_tensor(render(world_map, ahead[None], 64, supersample=DATASET_SUPERSAMPLE))
    torch.testing.assert_close(last, wm.encode(view)[0], atol=1e-5, rtol=1e-5)


def test_time_skip_composes_as_the_world_model_does(wm, world):
    world_map, start = world
    oracle = OracleWorldModel(wm, world_map, start)
    steps, seen = _turning_steps(2), []
    every = oracle.rollout(None, steps)
    skipped = oracle.rollout(None, steps, time_skip=4, on_step=lambda i, z: seen.append(i))
    assert skipped.latents.shape[1] == 2 and seen == [0, 1]
    torch.testing.assert_close(skipped.poses, A.integrate(torch.zeros(2, 3), A.step_actions_to_time_skip(steps, 4)))
    torch.testing.assert_close(skipped.poses, every.poses[:, [3, 7]], atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(skipped.latents, every.latents[:, [3, 7]], atol=1e-4, rtol=1e-4)


class _PixelModel:
    """Identity 'autoencoder' on 64x64 frames: energies on decoded pixels compare the true frames themselves."""

    class autoencoder:
        image_size = 64

    spacing, context_size, name = SPACING, 4, "pixels"

    def encode(self, images):
        return images.float()

    def decode(self, latents):
        return latents.float()

    def sampler(self, *args, **kwargs):
        return None


def test_psnr_ranking_with_the_oracle_finds_the_true_path(world):
    from nwm.planning.constraints import waypoints_to_steps
    world_map, start = world
    policy_samples = RandomSmoothPolicy(SPACING)()
    truth = policy_samples(1, torch.Generator().manual_seed(5))  # (1, T, 2) waypoints of the true path
    true_final = A.integrate(torch.zeros(3), waypoints_to_steps(truth)[0])[-1].double()
    goal_pose = A.compose(start, true_final.numpy())
    goal_image = images_to_tensor(render(world_map, goal_pose[None], 64, supersample=DATASET_SUPERSAMPLE))[0]
    policy = lambda n, g: torch.cat([policy_samples(n - 1, g), truth])
    oracle = OracleWorldModel(_PixelModel(), world_map, start)
    pool = rank_policy_samples(oracle, torch.zeros(4, 3, 64, 64), policy,
                               Energy(oracle, goal_image=goal_image, similarity="psnr"), n=8)
    assert float((pool.poses[pool.best, -1, :2].double() - true_final[:2]).norm()) < 0.5 * SPACING


def test_pose_target_ranking_with_the_oracle_picks_the_nearest_final_pose(wm, world):
    world_map, start = world
    oracle = OracleWorldModel(wm, world_map, start)
    target = torch.tensor([1.5, 0.3, 0.0])
    pool = rank_policy_samples(oracle, torch.zeros(4, 4, 16, 16), RandomSmoothPolicy(SPACING)(),
                               Energy.pose_target(target), n=6)
    assert pool.best == int((pool.poses[:, -1, :2] - target[:2]).norm(dim=-1).argmin())


def test_dataset_oracle_renders_as_the_dataset_was_made(wm, tmp_path):
    from nwm.data.datasets import TrajectorySplit
    from nwm.metrics.image import capped_psnr
    from nwm.worlds.dataset import make_dataset
    make_dataset(tmp_path, n_maps=0, n_test_maps=1, trajectories_per_map=1, steps=4, supersample=1, progress=False)
    assert DatasetOracle.unavailable_reason(tmp_path) is None
    assert "trajectories.json" in DatasetOracle.unavailable_reason(tmp_path / "splits")
    split = TrajectorySplit.open(tmp_path, tmp_path / "splits" / "test", data_config=tmp_path / "data_config.yaml",
                                 progress=False)
    name = split.names[0]
    oracle = DatasetOracle(tmp_path, wm).at(name, split.poses[name][0])
    assert oracle.render_settings["supersample"] == 1
    recorded = images_to_tensor(split.frames.frames(name, [0, 1, 2, 3]))
    rendered = oracle.views(split.poses[name])
    assert float(capped_psnr(rendered, recorded).min()) > 30  # the same views, up to the JPEG files


def test_looking_around_scores_where_a_candidate_stands_not_where_it_faces(wm, world):
    """A candidate at the goal's position facing 0.6 rad away looks unlike the goal; turned back it is the goal."""
    from nwm.planning.energy import look_around_offsets, score_candidates, turned_last_step
    world_map, start = world
    oracle = OracleWorldModel(wm, world_map, start)
    steps = _turning_steps(2)
    rel = A.integrate(torch.zeros(2, 3), steps)
    goal_pose = A.compose(start, rel[0, -1].double().numpy())  # candidate 0 ends exactly at the goal pose
    steps[0, -1, 2] += 0.6                                      # ... but facing 0.6 rad to its left
    goal_view = images_to_tensor(render(world_map, goal_pose[None], 64, supersample=DATASET_SUPERSAMPLE))
    straight = Energy(oracle, goal_image=goal_view[0])
    around = Energy(oracle, goal_image=goal_view[0], look_around=(-0.6, 0.6))
    assert around.look_around == (0.0, -0.6, 0.6) == look_around_offsets([0, -0.6, 0.6, -0.6])
    scored_straight = score_candidates(oracle, torch.zeros(1, 4, 4, 16, 16), steps, straight)
    scored = score_candidates(oracle, torch.zeros(1, 4, 4, 16, 16), steps, around)
    assert float(scored.energies[0]) == pytest.approx(0.0, abs=1e-6)  # latent MSE 0: the goal's own view
    assert float(scored_straight.energies[0]) > 1e-4
    torch.testing.assert_close(scored.rollout.latents, scored_straight.rollout.latents)  # the shown views: straight
    # two repeats: the rows are laid out per look, then per repeat
    repeated = score_candidates(oracle, torch.zeros(1, 4, 4, 16, 16), steps, around, repeats=2)
    torch.testing.assert_close(repeated.energies, scored.energies)
    # turning the last step keeps every position and turns only the final yaw
    moved, kept = A.integrate(torch.zeros(2, 3), turned_last_step(steps, 0.6)), A.integrate(torch.zeros(2, 3), steps)
    torch.testing.assert_close(moved[..., :2], kept[..., :2])
    torch.testing.assert_close(moved[:, -1, 2] - kept[:, -1, 2], torch.full((2,), 0.6))
    with pytest.raises(ValueError, match="once per offset"):
        around(oracle.rollout(None, steps), steps, rel)
    with pytest.raises(ValueError, match="within"):
        look_around_offsets([float("nan")])
    with pytest.raises(ValueError, match="goal_term"):
        Energy.pose_target(goal_pose, look_around=(0.3,))


def test_a_learned_model_imagines_every_look_with_the_rows_own_noise(wm):
    """A look turned by a hair is the straight imagining again, not another draw: the looks share their noise."""
    from nwm.planning.energy import score_candidates
    steps = _turning_steps(3)
    goal = torch.randn(4, 16, 16)
    context = torch.randn(1, 4, 4, 16, 16)
    straight = score_candidates(wm, context, steps, Energy(wm, goal_latent=goal), seed=4, time_skip=8)
    hair = score_candidates(wm, context, steps, Energy(wm, goal_latent=goal, look_around=(1e-6,)), seed=4, time_skip=8)
    torch.testing.assert_close(hair.energies, straight.energies, atol=1e-5, rtol=1e-4)
    other_seed = score_candidates(wm, context, steps, Energy(wm, goal_latent=goal), seed=5, time_skip=8)
    assert not torch.allclose(other_seed.energies, straight.energies, atol=1e-5, rtol=1e-4)  # the noise matters
