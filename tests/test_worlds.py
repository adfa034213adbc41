"""The embedded world: maps, renderer (against analytic geometry), exploration, datasets, CLI."""
from __future__ import annotations

import argparse
import json
import math

import numpy as np
import pytest

from nwm.data.trajectory_folder import read_data_config, read_frame, read_poses, read_traj_names
from nwm.worlds import (EYE_HEIGHT, FAMILIES, FPS, HELDOUT_SEEDS, METRIC_WAYPOINT_SPACING,
                        ROBOT_RADIUS, TRAIN_SEEDS, WALL_HEIGHT, Camera, WorldMap, cast_columns,
                        explore, make_map, map_for_trajectory, render, render_depth,
                        split_of)
from nwm.worlds.dataset import split_maps
from nwm.worlds.render import _downsample
from nwm.worlds_cli import add_world_commands

RED = 0  # PALETTE index


def _single_wall(d: float) -> WorldMap:
    """A long red wall across the view at x = d, seen from the origin looking along +x."""
    return WorldMap("wall", "test", 0, (-1, -60, d + 1, 60), [[d, -50.0, d, 50.0]], [RED])


def _wall_rows(image: np.ndarray) -> np.ndarray:
    """(H, W) mask of red wall pixels (floor is grey, sky blue)."""
    rgb = image.astype(int)
    return rgb[..., 0] - np.maximum(rgb[..., 1], rgb[..., 2]) > 25


@pytest.mark.parametrize("d", [4.0, 2.7, 9.3])
def test_wall_rows_follow_pinhole_formula(d):
    camera = Camera()
    pose = np.zeros((1, 3))
    depth = render_depth(_single_wall(d), pose)[0]
    np.testing.assert_allclose(depth, d, rtol=1e-5)  # a plane facing the camera: constant depth
    image = render(_single_wall(d), pose)[0]
    y = (np.arange(camera.height) + 0.5 - camera.height / 2) / camera.focal_px
    expected = (y >= (EYE_HEIGHT - WALL_HEIGHT) / d) & (y <= EYE_HEIGHT / d)
    assert expected.sum() > 3
    mask = _wall_rows(image)
    for column in range(camera.width):
        np.testing.assert_array_equal(mask[:, column], expected, err_msg=f"column {column}")


def test_wall_at_an_angle_has_depth_of_its_plane():
    # Wall x = 5 seen with yaw 30 deg: depth along the axis of column u is 5 / (cos(yaw) + u sin(yaw)).
    yaw = math.radians(30)
    depth = render_depth(_single_wall(5.0), [[0, 0, yaw]])[0]
    u = (np.arange(64) + 0.5 - 32) / Camera().focal_px
    np.testing.assert_allclose(depth, 5.0 / (math.cos(yaw) + u * math.sin(yaw)), rtol=1e-5)


@pytest.mark.parametrize("bearing_deg", [-30.0, 0.0, 20.0, 38.0])
def test_pillar_lands_in_expected_column(bearing_deg):
    dist, radius = 6.0, 0.4
    b = math.radians(bearing_deg)
    world = WorldMap("pillar", "test", 0, (-10, -10, 10, 10), np.zeros((0, 4)), [],
                     cylinders=[[dist * math.cos(b), dist * math.sin(b), radius]], cylinder_colors=[[3, 3]])
    camera = Camera()
    hits = cast_columns(world, np.zeros((1, 3)), camera)
    columns = np.nonzero(hits.is_cylinder[0])[0]
    # Left is +bearing and the image's x grows to the right: centre column = W/2 - f tan(bearing).
    expected_centre = camera.width / 2 - camera.focal_px * math.tan(b)
    observed_centre = (columns.min() + columns.max() + 1) / 2
    assert abs(observed_centre - expected_centre) <= 1.0
    half_width = camera.focal_px * (math.tan(b + math.asin(radius / dist)) - math.tan(b - math.asin(radius / dist))) / 2
    assert abs(len(columns) / 2 - half_width) <= 1.0
    image = render(world, np.zeros((1, 3)))[0]
    horizon = camera.height // 2
    r, g, b_ = image[horizon, int(expected_centre)].astype(int)
    assert g > r + 20 and g > b_ + 50      # the pillar's lime green (shaded), not sky or floor
    assert (np.diff(columns) == 1).all()   # one contiguous run of columns


def test_same_pose_same_pixels_and_batch_equals_one_by_one():
    world = make_map("rooms", 5)
    poses = world.sample_free_poses(7, np.random.default_rng(1))
    for supersample in (1, 2):
        batch = render(world, poses, supersample=supersample, max_batch=3)
        again = render(world, poses, supersample=supersample)
        np.testing.assert_array_equal(batch, again)
        for i, pose in enumerate(poses):
            np.testing.assert_array_equal(render(world, pose[None], supersample=supersample)[0], batch[i])
    # A small change of pose changes the frame (the renderer is exact at float poses).
    moved = poses[:1] + [[0.05, 0, 0]]
    assert (render(world, moved) != render(world, poses[:1])).any()


def test_supersampling_shape_and_block_average():
    world = make_map("yard", 2)
    poses = world.sample_free_poses(3, np.random.default_rng(2))
    assert render(world, poses, size=(48, 40), supersample=3).shape == (3, 48, 40, 3)
    fine = render(world, poses, size=128)
    np.testing.assert_array_equal(render(world, poses, size=64, supersample=2), _downsample(fine, 2))
    with pytest.raises(ValueError):
        render(world, poses, supersample=0)


@pytest.mark.parametrize("family", FAMILIES)
def test_maps_are_closed_and_free_poses_are_free(family):
    world = make_map(family, 11)
    poses = world.sample_free_poses(32, np.random.default_rng(3), clearance=0.5)
    assert world.is_free(poses[:, :2], 0.5).all()
    assert np.isfinite(render_depth(world, poses)).all()   # every ray meets a wall: the map is closed
    assert len(world.segments) > 10 and (world.segment_colors >= 0).all()
    # Inside a solid wall is never free, whatever the radius.
    x0, y0, x1, y1 = world.solids[0]
    assert not world.is_free([(x0 + x1) / 2, (y0 + y1) / 2], 0.0)


def test_maps_deterministic_by_seed_and_splits_disjoint():
    for family in FAMILIES:
        assert make_map(family, 7).to_dict() == make_map(family, 7).to_dict()
        assert make_map(family, 7).to_dict()["segments"] != make_map(family, 8).to_dict()["segments"]
    assert TRAIN_SEEDS.stop <= HELDOUT_SEEDS.start   # disjoint ranges
    assert split_of(0) == "train" and split_of(HELDOUT_SEEDS.start) == "heldout"
    with pytest.raises(ValueError):
        split_of(-1)
    train = split_maps("train", 9, seed=3)
    test = split_maps("test", 9, seed=3)
    assert {split_of(s) for _, s in train} == {"train"} and {split_of(s) for _, s in test} == {"heldout"}
    assert {f for f, _ in train} == set(FAMILIES)


def test_map_json_round_trip(tmp_path):
    world = make_map("yard", 4)
    path = tmp_path / "m.json"
    world.save_json(path)
    back = WorldMap.load_json(path)
    assert back.to_dict() == world.to_dict()
    poses = world.sample_free_poses(4, np.random.default_rng(0))
    np.testing.assert_array_equal(render(back, poses), render(world, poses))
    broken = world.to_dict()
    del broken["segments"]
    with pytest.raises(ValueError):
        WorldMap.from_dict(broken)


@pytest.mark.parametrize("family", FAMILIES)
def test_exploration_never_collides_and_steps_about_spacing(family):
    world = make_map(family, 21)
    poses = explore(world, 6, 80, np.random.default_rng(5))
    assert poses.shape == (6, 80, 3)
    assert world.is_free(poses[..., :2], ROBOT_RADIUS).all()
    # No step passes through a wall: points along each step are free too.
    f = np.linspace(0, 1, 6)[:, None, None, None]
    along = poses[None, :, :-1, :2] * (1 - f) + poses[None, :, 1:, :2] * f
    assert world.is_free(along, ROBOT_RADIUS * 0.9).all()
    steps = np.linalg.norm(np.diff(poses[..., :2], axis=1), axis=-1)
    assert 0.2 <= steps.mean() <= 0.3, steps.mean()
    assert steps.max() < 2 * ROBOT_RADIUS
    dyaw = np.abs(np.diff(np.unwrap(poses[..., 2], axis=1), axis=1))
    assert dyaw.max() <= 0.35 + 1e-9 and dyaw.mean() > 0.03     # smooth turns, but it does turn
    np.testing.assert_array_equal(poses, explore(world, 6, 80, np.random.default_rng(5)))


def test_dataset_round_trip_and_cli(tmp_path):
    out = tmp_path / "ds"
    parser = argparse.ArgumentParser()
    add_world_commands(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["world", "make", "--out", str(out), "--families", "maze", "yard",
                              "--maps", "2", "--test-maps", "1", "--trajectories", "2", "--steps", "12",
                              "--no-progress"])
    assert args.func(args) == 0
    train, test = read_traj_names(out / "splits" / "train"), read_traj_names(out / "splits" / "test")
    assert len(train) == 4 and len(test) == 2
    config = read_data_config(out / "data_config.yaml")
    assert config["metric_waypoint_spacing"] == METRIC_WAYPOINT_SPACING == 0.25 and config["fps"] == FPS
    assert config["camera"]["fov_deg"] == 90.0 and config["camera"]["eye_height"] == EYE_HEIGHT
    mapping = json.loads((out / "trajectories.json").read_text())
    for split, names in (("train", train), ("heldout", test)):
        for traj in names:
            world = map_for_trajectory(out, traj)
            assert mapping[traj] == world.name and traj.startswith(world.name)
            assert split_of(world.seed) == split
            poses = read_poses(out / traj)
            assert poses.shape == (12, 3) and world.is_free(poses[:, :2], ROBOT_RADIUS).all()
            frames = np.stack([read_frame(out / traj, i) for i in range(12)])
            truth = render(world, poses, supersample=config["supersample"])
            # JPEG quality 95 with 4:2:0 chroma (trajectory_folder) loses 2-3.3 levels on average on
            # these saturated colour edges; a wrong pose or map costs tens of levels.
            assert np.abs(frames.astype(int) - truth).mean() < 4.0
    # Poses written are exactly the exploration's: re-run it as make_dataset does.
    world = map_for_trajectory(out, train[0])
    rng = np.random.default_rng([0, world.seed, FAMILIES.index(world.family)])
    np.testing.assert_array_equal(read_poses(out / train[0]), explore(world, 2, 12, rng)[0])

    png = tmp_path / "preview.png"
    args = parser.parse_args(["world", "preview", str(out), "--out", str(png), "--rows", "2"])
    assert args.func(args) == 0 and png.stat().st_size > 1000
