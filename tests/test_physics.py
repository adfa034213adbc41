"""The embedded world's physics (nwm.worlds.physics): a robot with a bumper stops at walls, slides along them,
keeps inside the map, and a free move is exact."""
from __future__ import annotations

import numpy as np
import pytest

from nwm.worlds import FAMILIES, ROBOT_RADIUS, WorldMap, make_map, move, move_along

R = ROBOT_RADIUS


def _walled_room() -> WorldMap:
    """A 10 x 10 m map split at x = 5 by a solid wall 0.2 m thick (its faces x = 5 and x = 5.2)."""
    return WorldMap("room", "test", 0, (0, 0, 10, 10), [[5.0, 0.0, 5.0, 10.0], [5.2, 0.0, 5.2, 10.0]], [0, 1],
                    solids=[[5.0, 0.0, 5.2, 10.0]])


def test_walking_straight_into_a_wall_stops_a_radius_short_of_it():
    moved = move(_walled_room(), [3.0, 4.0, 0.0], [7.0, 4.0, 0.0])
    assert moved.collided
    assert moved.pose[0] == pytest.approx(5.0 - R, abs=0.01) and moved.pose[1] == pytest.approx(4.0)
    assert moved.travelled == pytest.approx(2.0 - R, abs=0.01)


def test_a_diagonal_approach_slides_along_the_wall():
    moved = move(_walled_room(), [3.0, 2.0, 0.0], [7.0, 6.0, 1.0])
    assert moved.collided and moved.pose[2] == 1.0                 # the yaw turns to the target's anyway
    # it reached the wall after 1.7 m of x (and of y), then kept only the motion along the wall: all 4 m of y
    assert moved.pose[0] == pytest.approx(5.0 - R, abs=0.01) and moved.pose[1] == pytest.approx(6.0, abs=0.01)
    assert moved.travelled == pytest.approx(np.hypot(2.0 - R, 2.0 - R) + 4.0 - (2.0 - R), abs=0.02)


def test_the_maps_bounds_stop_the_robot():
    open_map = WorldMap("open", "test", 0, (0, 0, 10, 10), np.zeros((0, 4)), [])
    moved = move(open_map, [5.0, 5.0, 0.0], [12.0, 5.0, 0.0])
    assert moved.collided and moved.pose[0] == pytest.approx(10.0 - R, abs=0.01)
    corner = move(open_map, [5.0, 5.0, 0.0], [-3.0, -4.0, 0.0])
    assert corner.collided and np.allclose(corner.pose[:2], R, atol=0.01)   # slid into the corner and stopped


def test_a_free_move_is_exact():
    start, target = np.array([1.0, 1.5, 0.2]), np.array([3.3, 2.1, -0.4])
    moved = move(_walled_room(), start, target)
    assert not moved.collided and np.array_equal(moved.pose, target)
    assert moved.travelled == np.hypot(*(target[:2] - start[:2]))
    assert move(_walled_room(), start, start).travelled == 0.0


def test_a_start_inside_a_wall_stays_and_counts_as_a_collision():
    moved = move(_walled_room(), [5.1, 4.0, 0.0], [3.0, 4.0, 0.5])
    assert moved.collided and moved.travelled == 0.0 and np.array_equal(moved.pose, [5.1, 4.0, 0.5])
    off_map = move(_walled_room(), [-1.0, 4.0, 0.0], [3.0, 4.0, 0.0])
    assert off_map.collided and off_map.travelled == 0.0 and off_map.pose[0] == -1.0


def test_a_start_pressed_against_a_wall_moves_but_presses_no_further():
    world, start = _walled_room(), np.array([4.8, 4.0, 0.0])     # 0.2 m from the wall: its bumper is pressed in
    assert not move(world, start, [3.0, 4.0, 0.0]).collided       # backing away
    assert not move(world, start, [4.8, 6.0, 0.0]).collided       # along the wall
    into = move(world, start, [6.0, 4.0, 0.0])
    assert into.collided and into.pose[0] <= start[0] and into.travelled == pytest.approx(0.0, abs=1e-6)


@pytest.mark.parametrize("family", FAMILIES)
def test_random_moves_never_end_where_the_robot_does_not_fit(family):
    world = make_map(family, 7)
    rng = np.random.default_rng(3)
    pose = world.sample_free_poses(1, rng, clearance=R + 0.1)[0]
    bumps = 0
    for _ in range(150):
        target = pose + np.concatenate([rng.uniform(-2.0, 2.0, 2), rng.uniform(-np.pi, np.pi, 1)])
        moved = move(world, pose, target)
        assert world.is_free(moved.pose[:2], R), (pose, target, moved)
        assert moved.travelled <= np.hypot(*(target[:2] - pose[:2])) + 1e-9
        pose, bumps = moved.pose, bumps + moved.collided
    assert bumps > 0   # the walk did meet walls: the check above was put to the test


def test_move_along_is_repeated_move():
    world = _walled_room()
    start = np.array([3.0, 2.0, 0.0])
    targets = np.array([[4.0, 2.0, 0.0], [5.5, 2.5, 0.3], [6.0, 3.0, 0.3], [3.0, 3.0, 3.0]])
    poses, collided = move_along(world, start, targets)
    pose = start
    for i, target in enumerate(targets):
        moved = move(world, pose, target)
        assert np.array_equal(poses[i], moved.pose) and collided[i] == moved.collided
        pose = moved.pose
    assert collided.tolist() == [False, True, True, False]
