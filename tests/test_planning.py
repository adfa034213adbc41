"""Planning: constraints as data, Eq. 3 energy, CEM (official and per-step), ranking of policy samples."""
import json
import math

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from nwm.data import actions as A
from nwm.models.autoencoder import TinyAutoencoder
from nwm.models.cdit import CDiT_models
from nwm.planning import (CEMConfig, Energy, ForbiddenCircle, ForbiddenPolygon, ForwardFirst, LeftRightFirst,
                          MaxSpeed, MaxTurnRate, NoLeftTurns, StraightThenForward, constraint_from_dict, evaluate,
                          official_params_to_steps, plan_cem, project, rank_policy_samples, satisfied, to_world,
                          violations, waypoints_to_steps)
from nwm.planning.energy import poses_of
from nwm.world_model import Rollout, WorldModel

ACTION_RULES = [ForwardFirst(), LeftRightFirst(), StraightThenForward(), NoLeftTurns(), MaxSpeed(0.3),
                MaxTurnRate(0.2)]
ALL = ACTION_RULES + [ForbiddenCircle(center=(1.0, -0.5), radius=0.4, hard=False, weight=3.0),
                      ForbiddenPolygon(points=((2, 0), (3, 0), (3, 1), (2, 1)))]


class PoseOnlyModel:
    """A stand-in world model whose rollout only integrates the poses: tests the optimiser alone."""
    spacing = 0.25

    def __init__(self):
        self.batches = []

    def sampler(self):
        return None

    def rollout(self, context, steps, sampler=None, *, seed=0, time_skip=1, feedback="latent", on_step=None):
        self.batches.append(steps.shape[0])
        n, t = steps.shape[:2]
        return Rollout(torch.zeros(n, t, 1, 1, 1), A.integrate(torch.zeros(n, 3), steps), seed)


CTX = torch.zeros(4, 1, 1, 1)


@pytest.fixture(scope="module")
def wm():
    torch.manual_seed(0)
    cdit = CDiT_models["CDiT-Ti/2"](context_size=4, input_size=16)
    for block in cdit.blocks:
        torch.nn.init.normal_(block.adaLN_modulation[-1].weight, std=0.02)
    torch.nn.init.normal_(cdit.final_layer.linear.weight, std=0.02)
    return WorldModel(cdit, TinyAutoencoder(64), device="cpu")


# ------------------------------------------------------------------------------------ constraints

def test_constraints_round_trip_through_json():
    for c in ALL:
        again = constraint_from_dict(json.loads(json.dumps(c.to_dict())))
        assert again == c and type(again) is type(c)
    assert ALL[-1].to_dict()["kind"] == "forbidden_polygon"


@pytest.mark.parametrize("bad", [
    {"kind": "teleport"}, {"kind": "max_speed", "metres_per_step": -1}, {"kind": "forbidden_circle", "radius": 0},
    {"kind": "forbidden_polygon", "points": [[0, 0], [1, 1], [2, 2]]}, {"kind": "no_left_turns", "speed": 1},
    {"kind": "forward_first", "forward_steps": 2.5}, {"kind": "forbidden_circle", "center": 3},
    {"kind": "forbidden_polygon", "points": [1, 2, 3]}, {"kind": "max_turn_rate", "rad_per_step": "fast"}, {"kind": "no_left_turns", "weight": -1}, {"radius": 1}])
def test_bad_constraints_fail_with_a_sentence(bad):
    with pytest.raises(ValueError, match=r"\w+ \w+"):
        constraint_from_dict(bad)


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), scale=st.floats(0.01, 2.0))
def test_projection_satisfies_every_hard_action_rule(seed, scale):
    steps = torch.randn(16, 8, 3, generator=torch.Generator().manual_seed(seed)) * scale
    projected = project(steps, ACTION_RULES)
    _, world = poses_of(projected)
    assert satisfied(projected, world, ACTION_RULES).all()
    for rule in ACTION_RULES:  # each one alone too
        alone = project(steps, [rule])
        assert satisfied(alone, poses_of(alone)[1], [rule]).all()


def test_paper_rules_zero_what_table_3_says():
    steps = torch.randn(2, 8, 3)
    ff = project(steps, [ForwardFirst()])
    assert (ff[:, :5, 1] == 0).all() and (ff[:, 5:, 0] == 0).all() and torch.equal(ff[:, :5, 0], steps[:, :5, 0])
    lr = project(steps, [LeftRightFirst()])
    assert (lr[:, :3, 0] == 0).all() and torch.equal(lr[:, 3:], steps[:, 3:])
    sf = project(steps, [StraightThenForward()])
    assert (sf[:, :3, 1:] == 0).all() and (sf[:, 3:, 0] >= 0).all()
    soft = project(steps, [ForwardFirst(hard=False)])
    assert torch.equal(soft, steps)  # soft rules are penalised, not projected


def test_zones_catch_poses_and_crossing_segments():
    circle = ForbiddenCircle(center=(0.75, 0.0), radius=0.1)
    straight = torch.tensor([[[0.25, 0.0, 0.0]] * 8])
    _, world = poses_of(straight)
    assert violations(straight, world, [circle]).item() >= 1
    _, shifted = poses_of(straight, start_pose=(0.0, 1.0, 0.0))  # the same path placed elsewhere
    assert violations(straight, shifted, [circle]).item() == 0
    # a triangle corner between two poses: only the segment touches it
    corner = ForbiddenPolygon(points=((0.3, -0.05), (0.45, -0.05), (0.3, 0.05)))
    one = torch.tensor([[[0.25, 0.0, 0.0], [0.25, 0.0, 0.0]]])
    assert violations(one, poses_of(one)[1], [corner]).item() == 1
    report = evaluate(one, poses_of(one)[1], [corner])
    assert math.isinf(report.penalty.item()) and not report.feasible.item()
    soft = ForbiddenPolygon(points=corner.points, hard=False, weight=2.5)
    assert evaluate(one, poses_of(one)[1], [soft]).penalty.item() == 2.5


def test_to_world_places_relative_poses():
    rel = torch.tensor([[[1.0, 0.0, 0.0]]])
    world = to_world((2.0, 3.0, math.pi / 2), rel)
    torch.testing.assert_close(world, torch.tensor([[[2.0, 4.0, math.pi / 2]]]))


def test_waypoints_to_steps_heads_along_each_displacement():
    waypoints = torch.tensor([[[0.25, 0.0], [0.5, 0.0], [0.5, 0.25], [0.5, 0.25], [0.25, 0.25]]])
    steps = waypoints_to_steps(waypoints)
    poses = A.integrate(torch.zeros(1, 3), steps)
    torch.testing.assert_close(poses[..., :2], waypoints, atol=1e-6, rtol=0)
    expected_yaw = torch.tensor([0, 0, math.pi / 2, math.pi / 2, math.pi])  # a standing step keeps its heading
    assert A.wrap_angle(poses[0, :, 2] - expected_yaw).abs().max() < 1e-6


# ------------------------------------------------------------------------------------ CEM

def test_official_parameterisation_worked_example():
    # s = (-0.1, 0.1, 0.2), spacing 0.25 m: d = ((0.9/2*7.5 - 2.5), (1.1/2*8 - 4)) = (0.875, 0.4) units
    # = (0.21875, 0.1) m; h = atan2(0.1, 0.21875) = 0.428778; |d| = 0.240520 m; last turn 0.2*pi.
    steps = official_params_to_steps(torch.tensor([[-0.1, 0.1, 0.2]], dtype=torch.float64), 8, 0.25)[0]
    h, norm = math.atan2(0.1, 0.21875), math.hypot(0.21875, 0.1)
    expected = torch.tensor([[0.21875, 0.1, h]] + [[norm, 0.0, 0.0]] * 6 + [[norm, 0.0, 0.2 * math.pi]],
                            dtype=torch.float64)
    torch.testing.assert_close(steps, expected, atol=1e-9, rtol=0)
    poses = A.integrate(torch.zeros(3, dtype=torch.float64), steps)  # the straight line k*d
    k = torch.arange(1, 9, dtype=torch.float64)
    torch.testing.assert_close(poses[:, :2], torch.stack([0.21875 * k, 0.1 * k], 1), atol=1e-9, rtol=0)


def test_yaw_quirk_changes_only_the_final_yaw():
    energy = Energy.pose_target((2.0, 0.3, 0.5), yaw_weight=1.0)
    runs = [plan_cem(PoseOnlyModel(), CTX, energy, CEMConfig(n_candidates=20, topk=4, repeats=1,
                                                              official_yaw_quirk=quirk), seed=3)
            for quirk in (False, True)]
    plain, quirky = runs
    torch.testing.assert_close(plain.iterations[0].params, quirky.iterations[0].params)
    torch.testing.assert_close(plain.steps[:, :2], quirky.steps[:, :2])
    torch.testing.assert_close(plain.steps[:-1], quirky.steps[:-1])
    s2 = plain.iterations[0].params[plain.iterations[0].elites, 2].mean()
    assert plain.steps[-1, 2].item() == pytest.approx(float(A.wrap_angle(s2 * math.pi)), abs=1e-5)
    assert quirky.steps[-1, 2].item() == pytest.approx(float(A.wrap_angle(s2 * math.pi ** 2)), abs=1e-5)


@pytest.mark.parametrize("parameterisation", ["official", "per_step"])
def test_cem_converges_on_an_analytic_energy(parameterisation):
    target = (1.6, 0.5, 0.0) if parameterisation == "official" else (1.5, 0.6, 0.8)
    energy = Energy.pose_target(target)
    config = CEMConfig(parameterisation=parameterisation, n_candidates=60, topk=6, iterations=8, repeats=1)
    result = plan_cem(PoseOnlyModel(), CTX, energy, config, seed=0)
    curve = [min(float(r.energies.min()), math.inf) for r in result.iterations]
    mean_elite = [float(r.energies[r.elites].mean()) for r in result.iterations]
    assert mean_elite[-1] < 0.5 * mean_elite[0]
    assert curve[-1] <= curve[0]
    final_distance = (result.world_poses[-1, :2] - torch.tensor(target[:2])).norm().item()
    assert final_distance < 0.1, (parameterisation, final_distance, curve)
    assert result.feasible and result.message == ""


def test_cem_seeded_by_policy_samples_reaches_a_sharp_turn_the_gaussian_fan_misses():
    """A goal 120 degrees to the left: the per-step preset (small yaw spread) cannot turn there in one
    iteration; a first population of policy samples that turn can, and its first iteration IS those samples."""
    turn = torch.linspace(0.1, 0.4, 10)[:, None, None]  # the policy: ten arcs, 0.1 .. 0.4 rad per step

    def arcs(n, generator):
        k = torch.arange(n) % 10
        steps = torch.zeros(n, 8, 3)
        steps[..., 0], steps[..., 2] = 0.25, turn[k, :, 0]
        return steps

    target = A.integrate(torch.zeros(1, 3), arcs(10, None)[7:8])[0, -1]   # where arc 7 ends
    energy = Energy.pose_target(target)
    config = dict(parameterisation="per_step", n_candidates=40, topk=4, iterations=1, repeats=1)
    gaussian = plan_cem(PoseOnlyModel(), CTX, energy, CEMConfig(**config), seed=0)
    seeded = plan_cem(PoseOnlyModel(), CTX, energy, CEMConfig(**config, first="policy"), seed=0, policy=arcs)
    assert torch.allclose(seeded.iterations[0].steps, arcs(40, None))
    miss = lambda plan: (plan.world_poses[-1, :2] - target[:2]).norm().item()
    assert miss(seeded) < 0.15 < 0.5 < miss(gaussian), (miss(seeded), miss(gaussian))
    with pytest.raises(ValueError, match="pass policy="):
        plan_cem(PoseOnlyModel(), CTX, energy, CEMConfig(**config, first="policy"), seed=0)
    with pytest.raises(ValueError, match="per_step"):
        CEMConfig(first="policy")


class ArcPolicy:
    """A policy with a 2-number latent space: z -> an arc turning 0.2 z0 rad per step at (1 + 0.2 z1) spacings."""
    noise_dim = 2

    def from_noise(self, z):
        z = torch.as_tensor(z, dtype=torch.float32)
        steps = torch.zeros(len(z), 8, 3)
        steps[..., 0], steps[..., 2] = 0.25 * (1 + 0.2 * z[:, 1:2]), 0.2 * z[:, 0:1]
        return steps

    def __call__(self, n, generator=None):
        return self.from_noise(torch.randn(n, 2, generator=generator))


def test_cem_in_the_policy_latent_space_stays_on_the_policy_and_finds_its_tail():
    """The goal is where the policy's z = (1.8, -1.2) leads, a sample it rarely draws: CEM over z finds it, and
    every candidate of every iteration (and the plan) is a sample the policy could have drawn."""
    policy = ArcPolicy()
    target = A.integrate(torch.zeros(1, 3), policy.from_noise(torch.tensor([[1.8, -1.2]])))[0, -1]
    config = CEMConfig(parameterisation="policy_noise", n_candidates=30, topk=5, iterations=5, repeats=1)
    result = plan_cem(PoseOnlyModel(), CTX, Energy.pose_target(target), config, seed=0, policy=policy)
    for it in result.iterations:
        assert it.params.shape == (30, 2)
        torch.testing.assert_close(it.steps, policy.from_noise(it.params))
    torch.testing.assert_close(result.steps, policy.from_noise(result.params[None])[0])
    assert result.iterations[0].std.tolist() == [1.0, 1.0] and result.iterations[0].mu.tolist() == [0.0, 0.0]
    first_miss = (result.iterations[0].world_poses[result.iterations[0].elites[0], -1, :2] - target[:2]).norm()
    miss = (result.world_poses[-1, :2] - target[:2]).norm()
    assert miss < 0.05 < first_miss, (float(miss), float(first_miss))
    with pytest.raises(ValueError, match="latent space"):
        plan_cem(PoseOnlyModel(), CTX, Energy.pose_target(target), config, seed=0, policy=lambda n, g: None)


def test_the_fallback_policy_has_a_latent_space_too():
    """Without a NoMaD the planners fall back to random smooth paths; CEM's default (policy_noise) runs on them."""
    from nwm.planning.policy import RandomSmoothPolicy
    policy = RandomSmoothPolicy(0.25, 8)(None, None)
    z = torch.randn(6, policy.noise_dim, generator=torch.Generator().manual_seed(1), dtype=torch.float64)
    torch.testing.assert_close(policy.from_noise(z), policy(6, torch.Generator().manual_seed(1)))
    lengths = torch.diff(policy.from_noise(3 * z), dim=1, prepend=torch.zeros(6, 1, 2)).norm(dim=-1)
    assert lengths.min() >= 0.7 * 0.25 * 0.99 and lengths.max() <= 1.3 * 0.25 * 1.01  # tails clamp, not escape
    config = CEMConfig(parameterisation="policy_noise", n_candidates=16, topk=4, iterations=2, repeats=1)
    result = plan_cem(PoseOnlyModel(), CTX, Energy.pose_target((2.0, 0.0, 0.0)), config, seed=0, policy=policy)
    assert result.feasible and result.iterations[1].params.shape == (16, 18)
    torch.testing.assert_close(result.steps, waypoints_to_steps(policy.from_noise(result.params[None]))[0])


def test_cem_hard_plans_satisfy_their_constraints_on_many_seeds():
    rules = [[ForwardFirst()], [LeftRightFirst()], [StraightThenForward()], [NoLeftTurns(), MaxSpeed(0.2)],
             [MaxTurnRate(0.05)]]
    for seed in range(8):
        for parameterisation in ("official", "per_step"):
            cons = rules[seed % len(rules)]
            energy = Energy.pose_target((1.5, 0.8, 0.3), constraints=cons)
            model = PoseOnlyModel()
            result = plan_cem(model, CTX, energy, CEMConfig(parameterisation=parameterisation, n_candidates=12,
                                                            topk=3, iterations=2, repeats=2), seed=seed)
            assert satisfied(result.steps[None], result.world_poses[None], cons).all(), (seed, cons)
            for it in result.iterations:
                assert satisfied(it.steps, it.world_poses, cons).all()
            assert model.batches[:2] == [24, 24]  # N x R in one batch per iteration


def test_a_projected_speed_limit_orders_candidates_by_energy_alone():
    """A scaled step lands a rounding over its limit (1e-8 m); that is no violation, so it must not order the
    candidates: CEM's elites under a speed limit are its lowest energies (they were not, before)."""
    rule = MaxSpeed(0.2)
    steps = rule.project(torch.randn(32, 8, 3, generator=torch.Generator().manual_seed(0)) * 0.3)
    report = evaluate(steps, poses_of(steps)[1], (rule,))
    assert (report.hard_counts == 0).all() and (report.hard_excess == 0).all()
    energy = Energy.pose_target((1.5, 0.8, 0.3), constraints=[rule])
    result = plan_cem(PoseOnlyModel(), CTX, energy, CEMConfig(parameterisation="per_step", n_candidates=16, topk=4,
                                                              iterations=1, repeats=1), seed=0)
    first = result.iterations[0]
    assert first.feasible.all() and first.elites.tolist() == torch.argsort(first.energies)[:4].tolist()


def test_cem_avoids_a_hard_zone_or_says_it_cannot():
    zone = ForbiddenCircle(center=(1.0, 0.0), radius=0.3)
    energy = Energy.pose_target((2.0, 0.0, 0.0), constraints=[zone])
    for seed in range(5):
        result = plan_cem(PoseOnlyModel(), CTX, energy, CEMConfig(parameterisation="per_step", n_candidates=40,
                                                                  topk=5, iterations=3, repeats=1,
                                                                  std=(0.05, 0.1, 0.25)), seed=seed)
        report = evaluate(result.steps[None], result.world_poses[None], [zone])
        assert result.feasible and bool(report.feasible[0]), (seed, result.message)  # a way round exists
        assert math.isfinite(result.energy) and result.source in ("mean", "best")
        if result.source == "best":  # the elites' mean crossed the zone: it says so
            assert "violates a hard constraint" in result.message
    inside = plan_cem(PoseOnlyModel(), CTX, energy, CEMConfig(n_candidates=8, topk=2, repeats=1),
                      start_pose=(1.0, 0.0, 0.0))
    assert not inside.feasible and inside.source == "least_violating"
    assert "start pose lies inside" in inside.message and math.isinf(inside.energy)


def test_cem_with_the_world_model_streams_iterations(wm):
    ctx = torch.randn(4, 4, 16, 16)
    goal = torch.randn(4, 16, 16)
    energy = Energy(wm, goal_latent=goal, similarity="latent", constraints=[NoLeftTurns()])
    seen, steps_seen = [], []
    config = CEMConfig(n_candidates=3, topk=2, iterations=2, repeats=2, horizon=2, parameterisation="per_step")
    result = plan_cem(wm, ctx, energy, config, sampler=wm.sampler("ddim", 2), seed=5,
                      on_iteration=seen.append, on_step=lambda it, i, n: steps_seen.append((it, i, n)))
    assert [it.index for it in seen] == [0, 1] and steps_seen == [(0, 1, 2), (0, 2, 2), (1, 1, 2), (1, 2, 2)]
    assert result.rollout.latents.shape == (1, 2, 4, 16, 16) and result.steps.shape == (2, 3)
    assert (result.steps[:, 2] <= 0).all() and math.isfinite(result.energy)
    assert seen[0].per_repeat.shape == (3, 2) and json.dumps(seen[0].to_dict())
    again = plan_cem(wm, ctx, energy, config, sampler=wm.sampler("ddim", 2), seed=5)
    torch.testing.assert_close(again.steps, result.steps)  # a seeded plan replays exactly


# ------------------------------------------------------------------------------------ energy + ranking

def test_energy_terms_follow_eq_3(wm):
    goal = torch.randn(4, 16, 16)
    soft = ForbiddenCircle(center=(0.5, 0.0), radius=0.2, hard=False, weight=2.0)
    energy = Energy(wm, goal_latent=goal, similarity="ssim", constraints=[soft, MaxSpeed(0.1, hard=False, weight=0.5)])
    steps = torch.tensor([[[0.25, 0.0, 0.0]] * 3, [[0.05, 0.0, 0.0]] * 3])
    latents = torch.stack([goal, torch.randn(4, 16, 16)])[:, None].expand(2, 3, 4, 16, 16)
    terms = energy(Rollout(latents, poses_of(steps)[0], 0), steps, poses_of(steps)[1])
    assert terms.goal[0].item() == pytest.approx(-1.0, abs=1e-4) and terms.goal[1] > -0.99  # -SSIM of the frames
    assert terms.state_penalty.tolist() == [2.0 * 2, 0.0] and terms.action_penalty.tolist() == [0.5 * 3, 0.0]
    torch.testing.assert_close(terms.total, terms.goal + terms.state_penalty + terms.action_penalty)
    with pytest.raises(ValueError, match="unknown similarity"):
        Energy(wm, goal_latent=goal, similarity="dreams")
    unsafe = lambda frames: torch.ones(frames.shape[:2], dtype=torch.bool)  # every frame flagged
    hard = Energy(wm, goal_latent=goal, frame_predicate=unsafe)(Rollout(latents, poses_of(steps)[0], 0), steps,
                                                                poses_of(steps)[1])
    assert torch.isinf(hard.total).all() and torch.isfinite(hard.soft_total).all()
    soft = Energy(wm, goal_latent=goal, frame_predicate=unsafe, predicate_hard=False, predicate_weight=0.5)
    assert soft(Rollout(latents, poses_of(steps)[0], 0), steps, poses_of(steps)[1]).predicate_penalty.tolist() == [1.5] * 2


def test_latent_shift_similarity_forgives_a_small_sideways_shift_only():
    from nwm.planning.energy import make_similarity
    goal = torch.randn(1, 4, 16, 16)
    turned = torch.cat([goal[..., 3:], torch.randn(1, 4, 16, 3)], -1)  # the view moved 3 columns sideways
    pred = torch.cat([goal, turned, torch.randn(1, 4, 16, 16)])
    latent, shift = make_similarity("latent"), make_similarity("latent_shift")
    assert shift(pred, goal)[0].item() == 0 and shift(pred, goal)[1].item() == pytest.approx(0, abs=1e-12)
    assert latent(pred, goal)[1] < -0.5                       # plain MSE sees only the shift
    assert shift(pred, goal)[2] < -1.5                        # an unrelated view stays far
    torch.testing.assert_close(make_similarity("latent_shift", max_shift=0)(pred, goal), latent(pred, goal))
    assert make_similarity("latent_shift", max_shift=2)(pred, goal)[1] < -0.5   # 3 columns is beyond 2
    with pytest.raises(ValueError, match="no overlap"):
        make_similarity("latent_shift", max_shift=16)(pred, goal)


def test_ranking_sorts_energies_and_picks_the_argmin(wm):
    ctx = torch.randn(1, 4, 4, 16, 16)
    energy = Energy(wm, goal_latent=torch.randn(4, 16, 16), similarity="latent",
                    constraints=[ForbiddenCircle(center=(0.9, 0.9), radius=0.3)])

    def policy(n, generator):  # metric waypoints (n, 4, 2), one of them through the zone
        steps = torch.tensor([0.25, 0.0]) + 0.1 * torch.randn(n, 4, 2, generator=generator)
        waypoints = steps.cumsum(1)
        waypoints[0] = torch.tensor([[0.3, 0.3], [0.6, 0.6], [0.9, 0.9], [1.2, 1.2]])
        return waypoints

    stages = []
    result = rank_policy_samples(wm, ctx, policy, energy, n=5, sampler=wm.sampler("ddim", 2), seed=2,
                                 on_progress=lambda s, d, t: stages.append(s))
    e = result.energies
    ordered = e[result.order]
    assert torch.all(ordered[1:] >= ordered[:-1])
    assert result.best == int(torch.argmin(e)) and result.ranks[result.best] == 0
    assert sorted(result.ranks.tolist()) == list(range(5)) and result.order[-1] == 0 and math.isinf(e[0])
    assert not result.all_rejected and {"sample", "rollout", "score"} <= set(stages)
    assert result.waypoints.shape == (5, 4, 2) and result.rollout.latents.shape[0] == 5
    json.dumps(result.to_dict())


def test_energy_colours_are_linear_in_energy_and_grey_when_rejected():
    from nwm.planning.problem import REJECTED_RGB, energy_colours
    colours = energy_colours([2.0, 0.0, 1.0, float("inf"), None, 0.5], feasible=[True] * 5 + [False])
    assert colours[1] == (40, 200, 60) and colours[0] == (255, 40, 60)  # lowest green, highest red
    assert colours[2] == (147, 120, 60)  # halfway
    assert colours[3] == colours[4] == colours[5] == REJECTED_RGB  # +inf, None, infeasible
    assert energy_colours(torch.tensor([3.0, 3.0])) == [(40, 200, 60)] * 2  # all equal: all the best colour


def test_dreamsim_and_lpips_say_what_is_missing(tmp_path):
    """Both need files that cannot be downloaded here: absent, each says what to install or where to put what."""
    import importlib.util
    from nwm.planning.energy import make_similarity
    if importlib.util.find_spec("dreamsim") is None:
        with pytest.raises(ImportError, match="dreamsim package"):
            make_similarity("dreamsim")
    else:
        with pytest.raises(FileNotFoundError, match="weights in"):
            make_similarity("dreamsim", cache_dir=tmp_path / "none")
    with pytest.raises(FileNotFoundError, match="LPIPS-Alex weights"):
        make_similarity("lpips", weights=tmp_path / "absent.pt")
