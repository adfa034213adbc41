"""Closed-loop navigation to far goals (nwm.planning.route, navigate, navigate_eval): the route of goal images
along the free-space shortest path, the loop's bookkeeping in the world with walls, the episodes every planner
drives, and the paired rows."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from nwm.models.autoencoder import TinyAutoencoder
from nwm.models.cdit import CDiT_models
from nwm.models.nomad import NoMaD
from nwm.planning.navigate import PLANNERS, NavigationConfig, Navigator
from nwm.planning.navigate_eval import NavigateSettings, planner_rows, sample_episodes
from nwm.planning.policy import NoMaDPolicy
from nwm.planning.route import Unreachable, clear_line, make_route, path_length
from nwm.world_model import WorldModel
from nwm.worlds import ROBOT_RADIUS, make_map

MAP = ("rooms", 1070000)


@pytest.fixture(scope="module")
def world_map():
    return make_map(*MAP)


@pytest.fixture(scope="module")
def navigator():
    torch.manual_seed(0)
    wm = WorldModel(CDiT_models["CDiT-Ti/2"](context_size=4, input_size=16), TinyAutoencoder(64), device="cpu")
    policy = NoMaDPolicy(NoMaD("tiny").eval(), spacing=wm.spacing)
    return Navigator(wm, policy, NavigationConfig(n_samples=4, budget_factor=0.5), sampler=wm.sampler("ddim", 2))


def far_apart(world_map, seed=0):
    rng = np.random.default_rng(seed)
    while True:
        a, b = world_map.sample_free_poses(2, rng, clearance=0.6)
        if np.linalg.norm(a[:2] - b[:2]) > 5:
            return a, b


def test_the_route_follows_free_space_with_a_node_every_spacing(world_map):
    start, goal = far_apart(world_map)
    route = make_route(world_map, start, goal, spacing=1.0)
    assert np.allclose(route.nodes[0, :2], start[:2]) and np.allclose(route.nodes[-1], goal)
    assert route.length >= np.linalg.norm(goal[:2] - start[:2]) - 1e-9 and route.length == path_length(route.path)
    gaps = np.linalg.norm(np.diff(route.nodes[:, :2], axis=0), axis=1)
    assert (gaps[:-1] <= 1.0 + 1e-6).all() and (gaps[:-1] > 0.5).all() and 0.5 <= gaps[-1] < 1.5
    assert all(clear_line(world_map, a, b) for a, b in zip(route.path[:-1], route.path[1:]))   # no leg through a wall
    heading = np.arctan2(*np.diff(route.nodes[:2, :2], axis=0)[0][::-1])
    assert route.nodes[0, 2] == pytest.approx(heading)                 # a node looks along the path


def test_a_goal_inside_a_wall_is_unreachable(world_map):
    start, _ = far_apart(world_map)
    x0, y0, x1, y1 = world_map.solids[0] if len(world_map.solids) else (0, 0, 0, 0)
    wall = np.array([(x0 + x1) / 2, (y0 + y1) / 2, 0.0])
    with pytest.raises(Unreachable, match="inside a wall"):
        make_route(world_map, start, wall, spacing=1.0)


def test_an_episode_drives_in_the_world_and_keeps_its_books(world_map, navigator):
    start, goal = far_apart(world_map, seed=1)
    told = []
    ep = navigator.run("nwm_rank", world_map, start, goal, on_plan=lambda e, step: told.append(step))
    assert told == ep.plans and len(ep.plans) >= 1
    poses = np.asarray(ep.poses)
    assert len(poses) == len(ep.bumped) + 1 and len(ep.bumped) <= ep.budget
    assert world_map.is_free(poses[:, :2], ROBOT_RADIUS - 1e-6).all()   # walls stop the robot
    assert sum(len(p.executed) for p in ep.plans) == len(ep.bumped)
    assert all(len(p.executed) <= navigator.config.execute for p in ep.plans)
    assert all(p.imagined.shape == p.seen.shape == (64, 64, 3) for p in ep.plans)   # what it expected, what it saw
    assert "imagined" not in ep.to_dict(1.0)["plans"][0]
    summary = ep.summary(1.0)
    assert summary["success"] == (np.linalg.norm(poses[-1, :2] - goal[:2]) <= 1.0)
    assert summary["spl"] <= float(summary["success"]) and summary["path_m"] >= 0
    again = navigator.run("nwm_rank", world_map, start, goal)
    assert np.allclose(again.poses, ep.poses)                           # seeded: a replay drives the same


@pytest.mark.parametrize("localise", ["odometry", "latent", "distance_head"])
def test_each_localiser_finds_the_start_node_and_aims_ahead(world_map, navigator, localise):
    start, goal = far_apart(world_map, seed=3)
    route = make_route(world_map, start, goal, spacing=1.0)
    nodes = navigator.views(world_map, route.nodes)
    frames = navigator.views(world_map, [route.nodes[0]] * navigator.frames)
    navigator.config.localise = localise
    try:
        closest, subgoal, _ = navigator.localise(frames, nodes, navigator.wm.encode(nodes), route, route.nodes[0], 0)
    finally:
        navigator.config.localise = "odometry"
    assert 0 <= closest <= navigator.config.radius and closest <= subgoal <= closest + 1
    if localise == "odometry":    # standing on node 0, it knows so
        assert (closest, subgoal) == (0, 1) and not navigator.arrived(closest, 0.0, len(nodes) - 1)
        assert navigator.arrived(len(nodes) - 1, 0.1, len(nodes) - 1)


def test_every_planner_plans_a_step_sequence(world_map, navigator):
    start, goal = far_apart(world_map, seed=2)
    frames = navigator.views(world_map, [start] * navigator.frames)
    image = navigator.views(world_map, [goal])[0]
    for planner in PLANNERS:
        if planner == "nwm_cem":
            continue   # CEM's loop is nwm.planning.cem's, tested there
        steps, imagined = navigator.plan(planner, world_map, frames, start, image, goal, seed=0)
        assert steps.shape == (8, 3) and torch.isfinite(steps).all(), planner
        assert (imagined is None) == (planner == "nomad") and (imagined is None or imagined.shape == image.shape)


def test_episodes_are_the_same_for_every_planner_and_lie_in_the_asked_range():
    settings = NavigateSettings(world="validation", n=6, min_path=4.0, max_path=8.0)
    episodes = sample_episodes(settings)
    assert episodes == sample_episodes(settings)
    assert all(4.0 - 0.3 <= e.path_m <= 8.0 + 0.3 for e in episodes)   # the grid's path, shortened by string pulling
    assert len({(e.family, e.map_seed) for e in episodes}) == 6
    with pytest.raises(ValueError, match="unknown planners"):
        NavigateSettings(planners=("teleport",))


def test_rows_pair_each_planner_with_nomad_by_episode():
    run = lambda success, collisions: [{"success": s, "spl": 0.5 * s, "collisions": c, "path_over_shortest": 1.2,
                                        "final_error_m": 0.5, "seconds_per_plan": 0.1, "n_plans": 10}
                                       for s, c in zip(success, collisions)]
    rows = planner_rows({"nomad": run([1, 0, 0, 1], [2, 1, 0, 3]), "nwm_rank": run([1, 1, 0, 1], [1, 1, 0, 1])})
    assert rows["nwm_rank"]["success"]["mean"] == 0.75 and rows["nomad"]["success"]["mean"] == 0.5
    assert rows["nwm_rank"]["vs_nomad"]["success"]["mean"] == pytest.approx(0.25)
    assert rows["nwm_rank"]["vs_nomad"]["success"]["se"] == pytest.approx(0.25)   # paired: one episode differs
    assert rows["nwm_rank"]["vs_nomad"]["collisions"]["mean"] == pytest.approx(-0.75)
    assert "vs_nomad" not in rows["nomad"]


@pytest.mark.slow
def test_nwm_navigate_drives_one_episode_and_draws_it(tmp_path, world_map):
    """`nwm navigate` on a held-out map with the shipped models: the episode's record and its picture."""
    import json

    from nwm.cli import main
    start, goal = far_apart(world_map, seed=4)
    code = main(["navigate", "--map", *map(str, MAP), "--start", *map(str, start), "--goal", *map(str, goal),
                 "--planner", "nomad", "--budget-factor", "0.5", "--out", str(tmp_path)])
    record = json.loads((tmp_path / "episode.json").read_text())
    assert code == 0 and (tmp_path / "episode.png").stat().st_size > 1000
    assert record["planner"] == "nomad" and len(record["poses"]) == record["steps"] + 1 and record["n_plans"] >= 1
    wall = world_map.solids[0]
    assert main(["navigate", "--map", *map(str, MAP), "--start", *map(str, start), "--goal",
                 str((wall[0] + wall[2]) / 2), str((wall[1] + wall[3]) / 2), "0", "--out", str(tmp_path)]) == 2
