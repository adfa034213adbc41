"""Property tests (hypothesis) for what the explorer does with what it is given: the drawn-path resampler
(server.paths), the request schemas, session documents as loaded from disk, and the constraint code the
planner applies (projection, forbidden rectangles vs an exact segment/rectangle test, parsing).
The pure pose <-> action algebra has its own properties in test_actions.py."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, assume, example, given, settings
from hypothesis import strategies as st
from pydantic import ValidationError

from nwm.data import actions as A
from nwm.planning import (ForbiddenPolygon, ForwardFirst, LeftRightFirst, MaxSpeed, MaxTurnRate, NoLeftTurns,
                          StraightThenForward, constraint_from_dict, evaluate, project, satisfied,
                          waypoints_to_steps)
from nwm.planning.constraints import CONSTRAINTS, Constraint
from nwm.planning.energy import poses_of
from server import paths
from server.schemas import Pose, Rect, RolloutRequest, SessionDoc
from server.errors import ExplorerError
from server.sessions import SessionStore

torch.set_num_threads(1)
relaxed = settings(deadline=None, max_examples=60, suppress_health_check=[HealthCheck.too_slow])

coord = st.floats(-20, 20, allow_nan=False, allow_infinity=False)
yaw = st.floats(-4 * math.pi, 4 * math.pi, allow_nan=False)
start_pose = st.tuples(coord, coord, yaw).map(lambda p: np.array(p, np.float64))
waypoints = st.lists(st.tuples(coord, coord), min_size=1, max_size=8)


def _dist_to_polyline(p, pts):
    a, b = pts[:-1], pts[1:]
    ab = b - a
    t = np.clip(((p - a) * ab).sum(1) / np.maximum((ab * ab).sum(1), 1e-18), 0, 1)
    return float(np.min(np.linalg.norm(a + t[:, None] * ab - p, axis=1)))


# ------------------------------------------------------------------------------ drawn paths -> actions
@relaxed
@given(start_pose, waypoints, st.floats(0.1, 4.0), st.integers(1, 64), st.sampled_from([1, 2, 4]))
def test_resampled_path_lies_on_the_polyline_and_integrates_back(start, wps, speed, max_steps, multiple_of):
    spacing = 0.25
    steps, poses = paths.polyline_to_steps(start, wps, spacing, speed, max_steps, multiple_of=multiple_of)
    assert steps.shape == poses.shape and steps.shape[1:] == (3,)
    assert len(steps) <= max_steps and len(steps) % multiple_of == 0
    assert np.isfinite(steps).all() and np.isfinite(poses).all()
    pts = np.concatenate([start[None, :2], np.asarray(wps, np.float64)], 0)
    lengths = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    step = spacing * speed
    assert len(steps) <= math.floor(lengths.sum() / step + 1e-6)
    if len(steps) == 0:
        return
    # every pose is on the drawn path, one step length of path apart (a chord is never longer than the arc)
    for p in poses[:, :2]:
        assert _dist_to_polyline(p, pts) < 1e-7
    chords = np.linalg.norm(np.diff(np.concatenate([start[None, :2], poses[:, :2]]), axis=0), axis=1)
    assert (chords <= step + 1e-7).all()
    # the per-step actions compose back to the poses, headings wrapped, model actions finite
    np.testing.assert_allclose(A.integrate(start, steps)[:, :2], poses[:, :2], atol=1e-7)
    assert (np.abs(A.wrap_angle(A.integrate(start, steps)[:, 2] - poses[:, 2])) < 1e-7).all()
    assert (poses[:, 2] >= -math.pi).all() and (poses[:, 2] < math.pi).all()
    assert np.isfinite(paths.model_actions(steps, spacing)).all()


@relaxed
@given(start_pose, st.integers(1, 6), st.floats(0.1, 4.0))
def test_repeated_points_never_give_nan(start, repeats, speed):
    wps = [tuple(start[:2])] * repeats + [(start[0] + 1.0, start[1])] + [(start[0] + 1.0, start[1])] * repeats
    steps, poses = paths.polyline_to_steps(start, wps, 0.25, speed, 64)
    assert np.isfinite(steps).all() and len(steps) == math.floor(1.0 / (0.25 * speed) + 1e-9)


@relaxed
@given(st.integers(0, 10_000), st.integers(1, 8))
def test_context_poses_end_at_the_start_and_step_one_spacing_or_stand_clear_of_walls(draw, ctx):
    from nwm.worlds import ROBOT_RADIUS, approach_poses, make_map
    world = make_map("rooms", 3)
    start = world.sample_free_poses(1, np.random.default_rng(draw), clearance=ROBOT_RADIUS)[0]
    back = approach_poses(world, start, ctx, 0.25)
    np.testing.assert_allclose(back[-1], start, atol=1e-9)
    assert world.is_free(back[:, :2], ROBOT_RADIUS).all()  # never behind or inside a wall
    steps = np.linalg.norm(np.diff(back[:, :2], axis=0), axis=1)
    assert np.allclose(steps, 0.25, atol=1e-9) or np.allclose(steps, 0.0)  # straight in, or standing still


# ------------------------------------------------------------------------------ schemas
any_float = st.floats(allow_nan=True, allow_infinity=True)


@relaxed
@given(any_float, any_float, any_float)
def test_pose_accepts_exactly_the_finite_bounded_values(x, y, a):
    ok = all(math.isfinite(v) for v in (x, y, a)) and abs(x) <= 1000 and abs(y) <= 1000 and abs(a) <= 4 * math.pi
    try:
        pose = Pose(x=x, y=y, yaw=a)
    except ValidationError:
        assert not ok
    else:
        assert ok and pose.as_list() == [x, y, a]


@relaxed
@given(any_float, any_float, any_float, any_float)
def test_rect_accepts_exactly_finite_bounded_ordered_corners(x0, y0, x1, y1):
    ok = all(math.isfinite(v) and abs(v) <= 1000 for v in (x0, y0, x1, y1)) and x1 > x0 and y1 > y0
    try:
        r = Rect(xmin=x0, ymin=y0, xmax=x1, ymax=y1)
    except ValidationError:
        assert not ok
    else:
        assert ok and (r.xmin, r.ymin, r.xmax, r.ymax) == (x0, y0, x1, y1)


json_leaf = st.one_of(st.none(), st.booleans(), st.integers(-10**12, 10**12), st.floats(allow_nan=False),
                      st.text(max_size=20))
json_value = st.recursive(json_leaf, lambda inner: st.one_of(st.lists(inner, max_size=5),
                                                             st.dictionaries(st.text(max_size=10), inner, max_size=5)),
                          max_leaves=30)
SESSION_KEYS = list(SessionDoc.model_fields)


@relaxed
@given(st.dictionaries(st.sampled_from(SESSION_KEYS), json_value, max_size=len(SESSION_KEYS)))
def test_session_documents_of_random_json_fail_with_a_session_error(doc):
    try:
        SessionStore.parse(json.dumps(doc).encode())
    except ExplorerError as e:
        assert e.status == 422 and str(e)
    else:  # random JSON cannot hold a model name, a start pose, actions, settings and one source
        raise AssertionError(f"accepted {doc!r}")


SOURCES = {"world": {"family": "rooms", "seed": 3}, "upload_id": "abc_123",
           "dataset": {"name": "embedded", "traj": "maze_0000002_t000", "t": 3}}
step = st.tuples(st.floats(-5, 5), st.floats(-5, 5), st.floats(-math.pi, math.pi))
point = st.tuples(coord, coord)


@relaxed
@given(st.sets(st.sampled_from(sorted(SOURCES))), st.none() | st.lists(point, max_size=4),
       st.none() | st.lists(step, max_size=4), st.dictionaries(st.sampled_from(["bogus", "speed"]), json_value,
                                                                max_size=1))
@example({"dataset"}, None, [(0.0, 0.0, 0.0)], {"speed": True})  # a boolean is not a speed (pydantic would make it 1.0)
@example({"dataset"}, None, [(0.0, 0.0, 0.0)], {"speed": 2})     # a JSON integer is
def test_session_documents_validate_exactly_with_one_source_and_valid_actions(sources, waypoints, actions, extra):
    doc = {"model": "embedded-ti", "start": {"x": 0.5, "y": -1.0, "yaw": 0.2}, "actions": actions,
           "waypoints": waypoints, "settings": {"seed": 7}, **{k: SOURCES[k] for k in sources}, **extra}
    ok = (len(sources) == 1 and bool(actions) and
          all(isinstance(v, (int, float)) and not isinstance(v, bool) and 0.1 <= v <= 4.0
              for k, v in extra.items() if k == "speed") and
          "bogus" not in extra)
    try:
        parsed = SessionStore.parse(json.dumps(doc).encode())
    except ExplorerError as e:
        assert not ok and e.status == 422, str(e)
    else:
        assert ok and [list(a) for a in parsed.actions] == [list(a) for a in actions]
        assert parsed.settings.seed == 7 and getattr(parsed, next(iter(sources))) is not None


@relaxed
@given(st.text(max_size=130))
def test_names_and_labels_are_bounded_printable_text(text):
    from server.schemas import ABArm, SaveSession
    ok_name, ok_label = 1 <= len(text) <= 120 and text.isprintable(), len(text) <= 40 and text.isprintable()
    doc = {"model": "embedded-ti", "start": {"x": 0.0, "y": 0.0}, "actions": [[0.25, 0.0, 0.0]],
           "settings": {"seed": 1}, "world": {"seed": 1}, "name": text}
    for ok, build in ((ok_name, lambda: SessionDoc(**doc)), (ok_name, lambda: SaveSession(rollout_id="r1", name=text)),
                      (ok_label, lambda: ABArm(label=text))):
        try:
            build()
        except ValidationError:
            assert not ok
        else:
            assert ok


def test_settings_bound_samples_and_origins():
    from server.schemas import MAX_SAMPLES
    from server.settings import Settings
    assert Settings(max_samples=MAX_SAMPLES).max_samples == MAX_SAMPLES
    for bad in ({"max_samples": MAX_SAMPLES + 1}, {"cors_origins": ["http://" + "a" * 600]}, {"cors_origins": [""]}):
        with pytest.raises(ValidationError):
            Settings(**bad)


@relaxed
@given(st.binary(max_size=300))
def test_session_bytes_from_disk_never_raise_anything_but_session_error(raw):
    try:
        SessionStore.parse(raw)
    except ExplorerError as e:
        assert e.status == 422


@relaxed
@given(st.sets(st.sampled_from(sorted(SOURCES))), st.none() | st.lists(point, max_size=4),
       st.none() | st.lists(step, max_size=4), st.booleans())
def test_rollout_requests_validate_exactly_with_one_source_and_one_nonempty_path(sources, waypoints, actions, bogus):
    body = {"waypoints": waypoints, "actions": actions, **{k: SOURCES[k] for k in sources}}
    if bogus:
        body["bogus"] = 1
    ok = len(sources) == 1 and (waypoints is None) != (actions is None) and bool(waypoints or actions) and not bogus
    try:
        request = RolloutRequest(**body)
    except ValidationError:
        assert not ok
    else:
        assert ok and (request.waypoints or request.actions)


# ------------------------------------------------------------------------------ constraints
ACTION_RULES = [ForwardFirst(), LeftRightFirst(), StraightThenForward(), NoLeftTurns(), MaxSpeed(0.3),
                MaxTurnRate(0.2)]
steps_batch = st.builds(lambda seed, scale, t: torch.randn(4, t, 3, generator=torch.Generator().manual_seed(seed),
                                                           dtype=torch.float64) * scale,
                        st.integers(0, 2**31 - 1), st.floats(0.01, 2.0), st.integers(1, 10))


@relaxed
@given(steps_batch, st.lists(st.sampled_from(ACTION_RULES), min_size=1, max_size=4))
def test_projection_is_idempotent_and_leaves_satisfying_steps_alone(steps, rules):
    once = project(steps, rules)
    torch.testing.assert_close(project(once, rules), once, atol=1e-12, rtol=0)
    assert satisfied(once, poses_of(once)[1], rules).all()
    ok = satisfied(steps, poses_of(steps)[1], rules)
    torch.testing.assert_close(once[ok], steps[ok], atol=1e-6, rtol=0)


def _segment_hits_rect(a, b, rect, margin):
    """Exact (Liang-Barsky): does segment a-b come within the rectangle shrunk by ``margin``?"""
    x0, y0, x1, y1 = rect[0] + margin, rect[1] + margin, rect[2] - margin, rect[3] - margin
    if x0 >= x1 or y0 >= y1:
        return False
    dx, dy = b[0] - a[0], b[1] - a[1]
    t0, t1 = 0.0, 1.0
    for p, q in ((-dx, a[0] - x0), (dx, x1 - a[0]), (-dy, a[1] - y0), (dy, y1 - a[1])):
        if abs(p) < 1e-15:
            if q < 0:
                return False
            continue
        r = q / p
        if p < 0:
            t0 = max(t0, r)
        else:
            t1 = min(t1, r)
        if t0 > t1:
            return False
    return True


def _grow(rect, margin):
    return (rect[0] - margin, rect[1] - margin, rect[2] + margin, rect[3] + margin)


rect_st = st.tuples(st.floats(-3, 3), st.floats(-3, 3), st.floats(0.05, 2.0), st.floats(0.05, 2.0)).map(
    lambda r: (r[0], r[1], r[0] + r[2], r[1] + r[3]))


@relaxed
@given(steps_batch, rect_st, start_pose)
def test_forbidden_rectangles_flag_exactly_the_segments_that_enter_them(steps, rect, start):
    """The server's forbidden zones are rectangles turned into ForbiddenPolygon (planning_host): a step is
    flagged iff its segment (previous pose -> its pose) meets the rectangle (up to a 1e-4 m margin)."""
    x0, y0, x1, y1 = rect
    zone = ForbiddenPolygon(points=((x0, y0), (x1, y0), (x1, y1), (x0, y1)))
    _, world = poses_of(steps, start_pose=tuple(start))
    flagged = evaluate(steps, world, [zone]).per_step["0:forbidden_polygon"]
    starts = torch.cat([torch.as_tensor(start[:2])[None, None].expand(steps.shape[0], 1, 2), world[:, :-1, :2]], 1)
    for b in range(steps.shape[0]):
        for t in range(steps.shape[1]):
            a_, b_ = starts[b, t].tolist(), world[b, t, :2].tolist()
            if _segment_hits_rect(a_, b_, rect, 1e-4):
                assert flagged[b, t], (a_, b_, rect)
            elif not _segment_hits_rect(a_, b_, _grow(rect, 1e-4), 0.0):
                assert not flagged[b, t], (a_, b_, rect)
    report = evaluate(steps, world, [zone])
    assert torch.equal(torch.isinf(report.penalty), flagged.any(-1))


@relaxed
@given(steps_batch, rect_st, st.floats(-50, 50), st.floats(-50, 50))
def test_zones_move_with_the_trajectory(steps, rect, tx, ty):
    x0, y0, x1, y1 = rect
    zone = ForbiddenPolygon(points=((x0, y0), (x1, y0), (x1, y1), (x0, y1)))
    moved = ForbiddenPolygon(points=((x0 + tx, y0 + ty), (x1 + tx, y0 + ty), (x1 + tx, y1 + ty), (x0 + tx, y1 + ty)))
    _, here = poses_of(steps)
    _, there = poses_of(steps, start_pose=(tx, ty, 0.0))
    a = evaluate(steps, here, [zone]).per_step["0:forbidden_polygon"]
    b = evaluate(steps, there, [moved]).per_step["0:forbidden_polygon"]
    # identical except for segments that graze an edge (within 1e-6 m: float rounding decides those)
    starts = torch.cat([torch.zeros(steps.shape[0], 1, 2, dtype=here.dtype), here[:, :-1, :2]], 1)
    for i, j in zip(*torch.nonzero(a != b, as_tuple=True)):
        s_, e_ = starts[i, j].tolist(), here[i, j, :2].tolist()
        assert _segment_hits_rect(s_, e_, _grow(rect, 1e-6), 0.0) and not _segment_hits_rect(s_, e_, rect, 1e-6)


@relaxed
@given(st.sampled_from(sorted(CONSTRAINTS)),
       st.dictionaries(st.sampled_from(["hard", "weight", "forward_steps", "sideways_steps", "straight_steps",
                                        "metres_per_step", "rad_per_step", "center", "radius", "points", "speed"]),
                       json_value, max_size=4))
def test_constraint_documents_parse_or_fail_with_value_error(kind, fields):
    try:
        c = constraint_from_dict({"kind": kind, **fields})
    except ValueError as e:
        assert str(e)
    else:
        assert isinstance(c, Constraint) and constraint_from_dict(json.loads(json.dumps(c.to_dict()))) == c


@relaxed
@given(st.integers(0, 2**31 - 1), st.integers(1, 10), st.floats(0.01, 1.0))
def test_policy_waypoints_become_steps_that_reach_them(seed, t, scale):
    g = torch.Generator().manual_seed(seed)
    wps = (torch.randn(3, t, 2, generator=g, dtype=torch.float64) * scale).cumsum(1)
    steps = waypoints_to_steps(wps)
    poses = A.integrate(torch.zeros(3, 3, dtype=torch.float64), steps)
    torch.testing.assert_close(poses[..., :2], wps, atol=1e-9, rtol=0)
    disp = torch.diff(wps, dim=1, prepend=torch.zeros(3, 1, 2, dtype=torch.float64))
    moving = disp.norm(dim=-1) > 1e-6
    heading = torch.atan2(disp[..., 1], disp[..., 0])
    assume(moving.any())
    assert (A.wrap_angle(poses[..., 2] - heading)[moving].abs() < 1e-9).all()

