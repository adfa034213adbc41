"""Pose <-> action conversions (nwm/data/actions.py): properties and the reference's worked numbers."""
import math

import numpy as np
import pytest
import torch
from hypothesis import example, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from nwm.data import actions

torch.set_num_threads(1)
# no per-example deadline: the 2-core machine is often busy, and a slow example is not a wrong one
relaxed = settings(deadline=None)

coord = st.floats(-50, 50, allow_nan=False)
angle = st.floats(-10, 10, allow_nan=False)
pose = st.tuples(coord, coord, angle).map(lambda p: np.array(p, np.float64))
step = st.tuples(st.floats(-2, 2), st.floats(-2, 2), st.floats(-math.pi, math.pi)).map(
    lambda p: np.array(p, np.float64))


def assert_same_pose(a, b, atol=1e-9):
    np.testing.assert_allclose(a[..., :2], b[..., :2], atol=atol)
    np.testing.assert_allclose(actions.wrap_angle(a[..., 2] - b[..., 2]), 0, atol=atol)


@relaxed
@given(pose, pose)
def test_compose_inverts_relative_pose(origin, target):
    delta = actions.relative_pose(origin, target)
    assert_same_pose(actions.compose(origin, delta), target)


@relaxed
@given(pose, step)
@example(np.array([0.0, 0.0, -5.387155820125051]), np.array([0.0, 0.0, -math.pi]))  # yaw back as pi - 1e-15
def test_relative_pose_inverts_compose(origin, delta):
    delta[2] = actions.wrap_angle(delta[2])
    relative = actions.relative_pose(origin, actions.compose(origin, delta))
    assert -math.pi <= relative[2] < math.pi
    assert_same_pose(relative, delta)  # on the circle: headings -pi and pi - 1e-15 are the same


@relaxed
@given(pose, st.lists(step, min_size=1, max_size=12))
def test_composed_steps_equal_direct_relative_pose(origin, steps):
    steps = np.stack(steps)  # (T, 3)
    path = actions.integrate(origin, steps)  # (T, 3)
    assert_same_pose(actions.compose_steps(steps), actions.relative_pose(origin, path[-1]))
    # the same holds for the action the model gets (Eq. 2 in the normalised convention)
    np.testing.assert_allclose(actions.metric_to_action(actions.compose_steps(steps), 0.25)[:2],
                               actions.poses_to_action(origin, path[-1], 0.25)[:2], atol=1e-8)


@relaxed
@given(st.lists(step, min_size=8, max_size=8), st.sampled_from([1, 2, 4, 8]))
def test_time_skip_groups_compose_to_the_same_end_pose(steps, skip):
    steps = np.stack(steps)  # (8, 3)
    grouped = actions.step_actions_to_time_skip(steps, skip)  # (8 / skip, 3)
    assert grouped.shape == (8 // skip, 3)
    assert_same_pose(actions.compose_steps(grouped), actions.compose_steps(steps))


def test_composition_is_not_a_plain_sum_when_the_path_turns():
    # turn left 90 degrees while stepping 1 forward, then step 1 forward: end at (1, 1), not (2, 0)
    steps = np.array([[1.0, 0.0, math.pi / 2], [1.0, 0.0, 0.0]])
    np.testing.assert_allclose(actions.compose_steps(steps), [1.0, 1.0, math.pi / 2], atol=1e-12)
    with pytest.raises(ValueError, match="divide"):
        actions.step_actions_to_time_skip(steps, 3)


@relaxed
@given(arrays(np.float64, (5, 2), elements=st.floats(-100, 100)))
def test_normalise_unnormalise_inverse(xy):
    np.testing.assert_allclose(actions.unnormalize_xy(actions.normalize_xy(xy)), xy, atol=1e-9)
    np.testing.assert_allclose(actions.normalize_xy(actions.unnormalize_xy(xy)), xy, atol=1e-9)


@relaxed
@given(pose, pose, st.sampled_from([0.12, 0.25, 0.38, 0.72]))
def test_metric_action_round_trip(origin, target, spacing):
    delta = actions.relative_pose(origin, target)
    action = actions.poses_to_action(origin, target, spacing)
    np.testing.assert_allclose(actions.action_to_metric(action, spacing), delta, atol=1e-9)


@settings(max_examples=50, deadline=None)
@given(arrays(np.float64, (4, 3), elements=st.floats(-50, 50)), arrays(np.float64, (4, 3), elements=st.floats(-50, 50)))
def test_numpy_and_torch_agree(origins, targets):
    for fn in (lambda o, t: actions.poses_to_action(o, t, 0.25), actions.relative_pose, actions.compose):
        expected = fn(origins, targets)
        got = fn(torch.from_numpy(origins), torch.from_numpy(targets))
        assert isinstance(got, torch.Tensor)
        np.testing.assert_allclose(got.numpy(), expected, atol=1e-9)
    steps = targets.reshape(2, 2, 3) / 25
    np.testing.assert_allclose(actions.compose_steps(torch.from_numpy(steps)).numpy(),
                               actions.compose_steps(steps), atol=1e-9)


@relaxed
@given(st.floats(-1e4, 1e4, allow_nan=False))
def test_wrap_angle_range(a):
    w = actions.wrap_angle(a)
    assert -math.pi <= w < math.pi
    assert abs(math.remainder(w - a, 2 * math.pi)) < 1e-9
    wt = actions.wrap_angle(torch.tensor([a], dtype=torch.float64))
    assert -math.pi <= wt.item() < math.pi
    assert actions.wrap_angle(math.pi) == -math.pi  # the interval is closed at -pi, open at pi


def test_worked_normalisation_numbers():
    # x: (x + 2.5) / 7.5 * 2 - 1; y: (y + 4) / 8 * 2 - 1   (docs/design.md, Actions)
    xy = np.array([[1.0, 0.0], [0.0, 4.0], [5.0, -4.0], [-2.5, 2.0], [64.0, 0.0]])
    expected = np.array([[-1 / 15, 0.0], [-1 / 3, 1.0], [1.0, -1.0], [-1.0, 0.5], [251 / 15, 0.0]])
    np.testing.assert_allclose(actions.normalize_xy(xy), expected, atol=1e-12)
    # the notebook's "Forward" [1, 0, 0] is dx = 5 spacing units; a normalised dx of 0 is 1.25 forward
    np.testing.assert_allclose(actions.unnormalize_xy(np.array([[1.0, 0.0], [0.0, 0.0]])),
                               [[5.0, 0.0], [1.25, 0.0]], atol=1e-12)
    np.testing.assert_allclose(actions.action_to_metric(np.array([1.0, 0.0, 0.5]), 0.25), [1.25, 0.0, 0.5])


def test_sixty_four_frames_straight_forward_is_far_outside_minus_one_one():
    # RECON spacing 0.25 m, 1 spacing unit per frame, heading 30 degrees in the world: no clipping
    heading = math.radians(30)
    t = np.arange(65)[:, None]
    poses = np.concatenate([0.25 * t * [math.cos(heading), math.sin(heading)], np.full((65, 1), heading)], 1)
    action = actions.poses_to_action(poses[0], poses[64], 0.25)
    np.testing.assert_allclose(action, [251 / 15, 0.0, 0.0], atol=1e-9)


def test_action_frame_is_forward_left_and_yaw_is_wrapped_not_normalised():
    origin = np.array([2.0, 3.0, math.pi / 2])  # facing +y
    target = np.array([1.0, 5.0, -3.0])  # 2 ahead, 1 to the left; yaw difference -3 - pi/2 wraps
    np.testing.assert_allclose(actions.relative_pose(origin, target), [2.0, 1.0, -3.0 - math.pi / 2 + 2 * math.pi],
                               atol=1e-12)
    np.testing.assert_allclose(actions.poses_to_action(origin, target, 0.5),
                               [(4 + 2.5) / 7.5 * 2 - 1, (2 + 4) / 8 * 2 - 1, 2 * math.pi - 3 - math.pi / 2],
                               atol=1e-12)
    np.testing.assert_allclose(actions.to_spacing_units(np.array([0.5, -1.0, 0.3]), 0.25), [2.0, -4.0, 0.3])


def test_relative_time():
    assert actions.relative_time(1) == 0.0078125
    assert actions.relative_time(-64) == -0.5
