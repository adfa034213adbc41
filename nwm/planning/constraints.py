"""Constraints as data: the paper's A_valid (action rules) and S_safe (forbidden zones), Eq. 3 / Table 3.

A constraint is a small frozen dataclass that serialises to JSON with a ``kind`` tag
(:meth:`Constraint.to_dict` / :func:`constraint_from_dict`) and validates itself on construction.
Each one is **hard** or **soft**:

- a hard *action* rule is enforced by projection, the way the paper enforces its constraints: the
  constrained components of the per-step actions are zeroed or clipped (:func:`project`), after which
  the rule holds exactly;
- a hard *zone* cannot be projected onto: a trajectory that enters it gets infinite energy (rejected);
- a soft constraint adds ``weight`` x (number of violating steps) to the energy, Eq. 3's sum of
  indicator penalties with ``weight`` as the penalty.

Actions here are metric per-step relative poses (..., T, 3): (dx forward, dy left) in metres and dyaw
in radians, each w.r.t. the previous pose (the world model's ``rollout`` steps). Zones live in the world
frame of the map; trajectories are placed in it by their world poses (B, T, 3) (``to_world`` composes
start-relative poses with the start's world pose). A step's state is the segment it drives, from the
previous pose to its own, so a step that cuts through a zone's corner counts even when both of its
poses are outside.

Action rules, with step indices 0-based (T = 8 in the paper):

==================== ===============================================================================
forward_first        steps < 5: translation (dx, 0) (no sideways motion); steps >= 5: (0, dy) (no forward
                     motion). Yaw is free: Table 3 constrains the translation u only.
left_right_first     steps < 3: forward motion zeroed (dx = 0). Later steps are free, as in Table 3.
straight_then_forward  our reading of Table 3's "straight for 3 steps, then forward": steps < 3 drive
                     straight along the start heading (dy = 0 and dyaw = 0); later steps never drive
                     backwards (dx >= 0), turning is free.
no_left_turns        dyaw <= 0 at every step (left = counter-clockwise = positive yaw).
max_speed            ||(dx, dy)|| <= metres_per_step at every step (projection scales the step down).
max_turn_rate        |dyaw| <= rad_per_step at every step (projection clips).
==================== ===============================================================================

All projections are component-wise zeroing, sign clipping or norm scaling, so applying several keeps
each of them satisfied: the result of :func:`project` satisfies every hard action rule at once.
"""
from __future__ import annotations

import math
from dataclasses import KW_ONLY, asdict, dataclass, fields
from typing import ClassVar, Sequence

import torch

from nwm.data import actions as A

TOLERANCE = 1e-6  # metres / radians of excess below which a step counts as satisfied

# --------------------------------------------------------------------------------------------- base


@dataclass(frozen=True)
class Constraint:
    """Base of every constraint: ``hard`` (project / reject) or soft with penalty ``weight`` per step
    (both keyword-only, so a rule's own parameters come first: ``MaxSpeed(0.3, hard=False)``)."""

    _: KW_ONLY
    hard: bool = True
    weight: float = 1.0
    kind: ClassVar[str] = ""
    is_action_rule: ClassVar[bool] = True

    def __post_init__(self):
        if not isinstance(self.hard, bool):
            raise ValueError(f"{self.kind}: 'hard' must be true or false, got {self.hard!r}")
        if not _finite(self.weight) or self.weight < 0:
            raise ValueError(f"{self.kind}: 'weight' must be a finite number >= 0, got {self.weight!r}")

    def excess(self, steps: torch.Tensor, world_poses: torch.Tensor) -> torch.Tensor:
        """(B, T) how far each step is outside the rule (metres or radians; 0 = satisfied)."""
        raise NotImplementedError

    def to_dict(self) -> dict:
        out = {"kind": self.kind}
        out.update(_plain(asdict(self)))
        return out


class ActionRule(Constraint):
    """A rule on the per-step actions; hard rules are enforced by :meth:`project`."""

    def project(self, steps: torch.Tensor) -> torch.Tensor:
        """Steps (..., T, 3) -> the nearest steps (component-wise) that satisfy the rule."""
        raise NotImplementedError


class StateRule(Constraint):
    """A forbidden zone on the world-frame trajectory (S_safe)."""

    is_action_rule: ClassVar[bool] = False


def _finite(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def _plain(value):
    # tuples -> lists so that to_dict() is what json.dumps / json.loads round-trips
    if isinstance(value, (tuple, list)):
        return [_plain(v) for v in value]
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    return value


def _phase(steps: torch.Tensor, first: int) -> torch.Tensor:
    """(T,) bool: True for step indices < first."""
    return torch.arange(steps.shape[-2], device=steps.device) < first


def _check_count(kind: str, name: str, value) -> None:
    if not isinstance(value, int) or isinstance(value, bool) or value < 0:
        raise ValueError(f"{kind}: '{name}' must be a whole number of steps >= 0, got {value!r}")


def _check_positive(kind: str, name: str, value) -> None:
    if not _finite(value) or value <= 0:
        raise ValueError(f"{kind}: '{name}' must be a finite number > 0, got {value!r}")


# ------------------------------------------------------------------------------------- action rules


@dataclass(frozen=True)
class ForwardFirst(ActionRule):
    """Forward only for ``forward_steps`` steps (u = (dx, 0)), then sideways only (u = (0, dy))."""

    forward_steps: int = 5
    kind: ClassVar[str] = "forward_first"

    def __post_init__(self):
        super().__post_init__()
        _check_count(self.kind, "forward_steps", self.forward_steps)

    def _masks(self, steps):
        first = _phase(steps, self.forward_steps)
        return first, ~first

    def project(self, steps):
        first, later = self._masks(steps)
        out = steps.clone()
        out[..., first, 1] = 0.0
        out[..., later, 0] = 0.0
        return out

    def excess(self, steps, world_poses):
        first, _ = self._masks(steps)
        return torch.where(first, steps[..., 1].abs(), steps[..., 0].abs())


@dataclass(frozen=True)
class LeftRightFirst(ActionRule):
    """Sideways first: forward motion zeroed (dx = 0) for the first ``sideways_steps`` steps."""

    sideways_steps: int = 3
    kind: ClassVar[str] = "left_right_first"

    def __post_init__(self):
        super().__post_init__()
        _check_count(self.kind, "sideways_steps", self.sideways_steps)

    def project(self, steps):
        out = steps.clone()
        out[..., _phase(steps, self.sideways_steps), 0] = 0.0
        return out

    def excess(self, steps, world_poses):
        return torch.where(_phase(steps, self.sideways_steps), steps[..., 0].abs(), torch.zeros_like(steps[..., 0]))


@dataclass(frozen=True)
class StraightThenForward(ActionRule):
    """Straight along the start heading for ``straight_steps`` (dy = 0, dyaw = 0), then never backwards
    (dx >= 0) with turning free. Our precise reading of the paper's "straight for 3 steps, then forward"."""

    straight_steps: int = 3
    kind: ClassVar[str] = "straight_then_forward"

    def __post_init__(self):
        super().__post_init__()
        _check_count(self.kind, "straight_steps", self.straight_steps)

    def project(self, steps):
        first = _phase(steps, self.straight_steps)
        out = steps.clone()
        out[..., first, 1] = 0.0
        out[..., first, 2] = 0.0
        out[..., ~first, 0] = out[..., ~first, 0].clamp(min=0.0)
        return out

    def excess(self, steps, world_poses):
        first = _phase(steps, self.straight_steps)
        straight = steps[..., 1].abs() + steps[..., 2].abs()
        backwards = (-steps[..., 0]).clamp(min=0.0)
        return torch.where(first, straight, backwards)


@dataclass(frozen=True)
class NoLeftTurns(ActionRule):
    """Never turn left: dyaw <= 0 at every step."""

    kind: ClassVar[str] = "no_left_turns"

    def project(self, steps):
        out = steps.clone()
        out[..., 2] = out[..., 2].clamp(max=0.0)
        return out

    def excess(self, steps, world_poses):
        return steps[..., 2].clamp(min=0.0)


@dataclass(frozen=True)
class MaxSpeed(ActionRule):
    """At most ``metres_per_step`` of translation per step (4 Hz: 0.25 m/step = 1 m/s)."""

    metres_per_step: float = 0.4
    kind: ClassVar[str] = "max_speed"

    def __post_init__(self):
        super().__post_init__()
        _check_positive(self.kind, "metres_per_step", self.metres_per_step)

    def project(self, steps):
        norm = steps[..., :2].norm(dim=-1, keepdim=True)
        scale = torch.where(norm > self.metres_per_step, self.metres_per_step / norm.clamp(min=1e-12),
                            torch.ones_like(norm))
        return torch.cat([steps[..., :2] * scale, steps[..., 2:]], -1)

    def excess(self, steps, world_poses):
        return (steps[..., :2].norm(dim=-1) - self.metres_per_step).clamp(min=0.0)


@dataclass(frozen=True)
class MaxTurnRate(ActionRule):
    """At most ``rad_per_step`` of turning per step, either way."""

    rad_per_step: float = 0.35
    kind: ClassVar[str] = "max_turn_rate"

    def __post_init__(self):
        super().__post_init__()
        _check_positive(self.kind, "rad_per_step", self.rad_per_step)

    def project(self, steps):
        out = steps.clone()
        out[..., 2] = out[..., 2].clamp(-self.rad_per_step, self.rad_per_step)
        return out

    def excess(self, steps, world_poses):
        return (steps[..., 2].abs() - self.rad_per_step).clamp(min=0.0)


# ------------------------------------------------------------------------------------- state rules


def _segment_starts(steps: torch.Tensor, world_poses: torch.Tensor) -> torch.Tensor:
    """(B, T, 2) the world position each step starts from: the start pose, then the previous poses.
    The start pose is recovered from the first pose and step (pose_0 = start composed with step_0)."""
    first_step_inverse = A.relative_pose(steps[..., 0, :], torch.zeros_like(steps[..., 0, :]))
    start = A.compose(world_poses[..., 0, :], first_step_inverse)
    return torch.cat([start[..., None, :2], world_poses[..., :-1, :2]], -2)


def _point_segment_distance(p, a, b):
    """Distance from points p (..., 2) to segments a-b (..., 2)."""
    ab = b - a
    t = ((p - a) * ab).sum(-1) / (ab * ab).sum(-1).clamp(min=1e-12)
    closest = a + t.clamp(0.0, 1.0)[..., None] * ab
    return (p - closest).norm(dim=-1)


def _cross(u, v):
    return u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]


@dataclass(frozen=True)
class ForbiddenCircle(StateRule):
    """A round forbidden zone: ``center`` (x, y) in world metres, ``radius`` in metres."""

    center: tuple = (0.0, 0.0)
    radius: float = 0.5
    kind: ClassVar[str] = "forbidden_circle"

    def __post_init__(self):
        super().__post_init__()
        if not isinstance(self.center, (tuple, list)) or len(self.center) != 2 or \
                not all(_finite(c) for c in self.center):
            raise ValueError(f"{self.kind}: 'center' must be two finite numbers (x, y), got {self.center!r}")
        object.__setattr__(self, "center", tuple(float(c) for c in self.center))
        _check_positive(self.kind, "radius", self.radius)

    def excess(self, steps, world_poses):
        """(B, T) depth (m) by which each step's segment reaches into the circle."""
        center = torch.tensor(self.center, dtype=world_poses.dtype, device=world_poses.device)
        a, b = _segment_starts(steps, world_poses), world_poses[..., :2]
        return (self.radius - _point_segment_distance(center, a, b)).clamp(min=0.0)


@dataclass(frozen=True)
class ForbiddenPolygon(StateRule):
    """A polygonal forbidden zone: ``points`` [(x, y), ...] in world metres, at least 3, any winding."""

    points: tuple = ((0.0, 0.0), (1.0, 0.0), (0.0, 1.0))
    kind: ClassVar[str] = "forbidden_polygon"

    def __post_init__(self):
        super().__post_init__()
        pts = ()
        if isinstance(self.points, (list, tuple)) and all(isinstance(p, (list, tuple)) for p in self.points):
            pts = tuple(tuple(p) for p in self.points)
        if len(pts) < 3 or not all(len(p) == 2 and all(_finite(c) for c in p) for p in pts):
            raise ValueError(f"{self.kind}: 'points' must be at least 3 finite (x, y) pairs, got {self.points!r}")
        area2 = sum(x0 * y1 - x1 * y0 for (x0, y0), (x1, y1) in zip(pts, pts[1:] + pts[:1]))
        if abs(area2) < 1e-12:
            raise ValueError(f"{self.kind}: the points {self.points!r} enclose no area")
        object.__setattr__(self, "points", tuple((float(x), float(y)) for x, y in pts))

    def _inside(self, p, verts):
        # even-odd ray casting: p (..., 2), verts (V, 2) -> (...) bool
        v0, v1 = verts, verts.roll(-1, 0)
        px, py = p[..., None, 0], p[..., None, 1]
        crosses = (v0[:, 1] > py) != (v1[:, 1] > py)
        x_at = v0[:, 0] + (py - v0[:, 1]) * (v1[:, 0] - v0[:, 0]) / (v1[:, 1] - v0[:, 1]).where(
            crosses, torch.ones_like(v0[:, 1]))
        return ((crosses & (px < x_at)).sum(-1) % 2) == 1

    def excess(self, steps, world_poses):
        """(B, T) for each step's segment: the depth (m) of its deepest end inside the polygon, or
        TOLERANCE-plus when it only crosses an edge (both ends outside)."""
        verts = torch.tensor(self.points, dtype=world_poses.dtype, device=world_poses.device)  # (V, 2)
        a, b = _segment_starts(steps, world_poses), world_poses[..., :2]                         # (B, T, 2)
        e0, e1 = verts, verts.roll(-1, 0)

        def depth(p):
            inside = self._inside(p, verts)
            dist = _point_segment_distance(p[..., None, :], e0, e1).min(-1).values
            return torch.where(inside, dist, torch.zeros_like(dist))

        # proper crossing of segment a-b with any edge (orientation test)
        ab, a_, b_ = (b - a)[..., None, :], a[..., None, :], b[..., None, :]
        d1, d2 = _cross(ab, e0 - a_), _cross(ab, e1 - a_)
        edge = e1 - e0
        d3, d4 = _cross(edge, a_ - e0), _cross(edge, b_ - e0)
        crossing = ((d1 * d2 < 0) & (d3 * d4 < 0)).any(-1)
        ends = torch.maximum(depth(a), depth(b))
        return torch.where(crossing, ends.clamp(min=2 * TOLERANCE), ends)


# ------------------------------------------------------------------------------ registry and JSON

CONSTRAINTS: dict[str, type[Constraint]] = {c.kind: c for c in (
    ForwardFirst, LeftRightFirst, StraightThenForward, NoLeftTurns, MaxSpeed, MaxTurnRate,
    ForbiddenPolygon, ForbiddenCircle)}


def constraint_from_dict(data: dict) -> Constraint:
    """The constraint a :meth:`Constraint.to_dict` describes; unknown kinds or fields fail clearly."""
    if not isinstance(data, dict) or "kind" not in data:
        raise ValueError(f"a constraint must be an object with a 'kind' (one of {sorted(CONSTRAINTS)}), got {data!r}")
    kind = data["kind"]
    if kind not in CONSTRAINTS:
        raise ValueError(f"unknown constraint kind {kind!r}; known: {sorted(CONSTRAINTS)}")
    cls = CONSTRAINTS[kind]
    allowed = {f.name for f in fields(cls)}
    extra = sorted(set(data) - allowed - {"kind"})
    if extra:
        raise ValueError(f"{kind}: unknown field(s) {extra}; allowed: {sorted(allowed)}")
    kwargs = {k: v for k, v in data.items() if k != "kind"}
    for name in ("center", "points"):
        if name in kwargs and isinstance(kwargs[name], list):
            kwargs[name] = tuple(tuple(p) if isinstance(p, list) else p for p in kwargs[name])
    return cls(**kwargs)


# ---------------------------------------------------------------------------------------- evaluation


def to_world(start_pose, relative_poses: torch.Tensor) -> torch.Tensor:
    """Poses (..., T, 3) relative to a start pose -> world poses, given the start's world pose (3,)."""
    start = torch.as_tensor(start_pose, dtype=relative_poses.dtype, device=relative_poses.device)
    return A.compose(start.expand(*relative_poses.shape[:-1], 3), relative_poses)


def project(steps: torch.Tensor, constraints: Sequence[Constraint]) -> torch.Tensor:
    """Apply every hard action rule to metric per-step actions (..., T, 3), in order."""
    for c in constraints:
        if c.hard and c.is_action_rule:
            steps = c.project(steps)
    return steps


@dataclass
class ConstraintReport:
    """How a batch of trajectories fares against a list of constraints.

    per_step: {"<index>:<kind>": (B, T) bool violated steps}, in the order of the constraint list.
    """

    counts: torch.Tensor       # (B,) violating (constraint, step) pairs, hard and soft (Eq. 3's indicators)
    hard_counts: torch.Tensor  # (B,) of those, from hard constraints
    penalty: torch.Tensor      # (B,) soft: sum of weight x violating steps; +inf if any hard one is violated
    excess: torch.Tensor       # (B,) summed excess (m / rad) over all constraints
    hard_excess: torch.Tensor  # (B,) of that, from hard constraints: ranks the least violating
    per_step: dict

    @property
    def satisfied(self) -> torch.Tensor:
        """(B,) bool: no constraint (hard or soft) is violated anywhere."""
        return self.counts == 0

    @property
    def feasible(self) -> torch.Tensor:
        """(B,) bool: no hard constraint is violated."""
        return self.hard_counts == 0


def evaluate(steps: torch.Tensor, world_poses: torch.Tensor, constraints: Sequence[Constraint]) -> ConstraintReport:
    """Check (B, T, 3) metric steps and their (B, T, 3) world poses against every constraint."""
    batch = steps.shape[:-2]
    zeros = torch.zeros(batch, dtype=torch.float64, device=steps.device)
    counts, hard_counts = zeros.clone().long(), zeros.clone().long()
    penalty, excess_sum, hard_excess, per_step = zeros.clone(), zeros.clone(), zeros.clone(), {}
    for i, c in enumerate(constraints):
        excess = c.excess(steps, world_poses).double()
        bad = excess > TOLERANCE
        excess = torch.where(bad, excess, 0.0)  # a projection's rounding (1e-8 over) must not order candidates
        n = bad.sum(-1)
        per_step[f"{i}:{c.kind}"] = bad
        counts += n
        excess_sum += excess.sum(-1)
        if c.hard:
            hard_counts += n
            hard_excess += excess.sum(-1)
        else:
            penalty += c.weight * n
    penalty = torch.where(hard_counts > 0, torch.full_like(penalty, math.inf), penalty)
    return ConstraintReport(counts, hard_counts, penalty, excess_sum, hard_excess, per_step)


def violations(steps: torch.Tensor, world_poses: torch.Tensor, constraints: Sequence[Constraint]) -> torch.Tensor:
    """(B,) number of violating (constraint, step) pairs."""
    return evaluate(steps, world_poses, constraints).counts


def violating_steps(steps: torch.Tensor, world_poses: torch.Tensor, constraints: Sequence[Constraint]) -> torch.Tensor:
    """(B, T) bool: the steps at which any constraint is violated (what the explorer marks on a path)."""
    bad = torch.zeros(steps.shape[:-1], dtype=torch.bool, device=steps.device)
    for step_bad in evaluate(steps, world_poses, constraints).per_step.values():
        bad |= step_bad
    return bad


def forbidden_zones(rects=(), circles=()) -> list[Constraint]:
    """The explorer's drawn zones as hard rules: rectangles [xmin, ymin, xmax, ymax] and circles
    [cx, cy, r], world metres."""
    return ([ForbiddenPolygon(points=((x0, y0), (x1, y0), (x1, y1), (x0, y1))) for x0, y0, x1, y1 in rects]
            + [ForbiddenCircle(center=(cx, cy), radius=r) for cx, cy, r in circles])


def satisfied(steps: torch.Tensor, world_poses: torch.Tensor, constraints: Sequence[Constraint]) -> torch.Tensor:
    """(B,) bool: every constraint holds at every step."""
    return evaluate(steps, world_poses, constraints).satisfied


# ------------------------------------------------------------------------------- policy waypoints


def waypoints_to_steps(waypoints: torch.Tensor, eps: float = 1e-6) -> torch.Tensor:
    """Metric waypoints (..., T, 2) in the start frame (no yaw) -> metric per-step actions (..., T, 3).

    Each waypoint gets the heading of the displacement that reaches it (as the official CEM derives
    yaw from atan2 of the step); a (near-)zero displacement keeps the previous heading. Step i is then
    pose i relative to pose i-1 (pose 0 = the start, heading 0), via ``actions.relative_pose``.
    """
    disp = torch.diff(waypoints, dim=-2, prepend=torch.zeros_like(waypoints[..., :1, :]))
    heading = torch.zeros_like(waypoints[..., 0, 0])
    headings = []
    for i in range(waypoints.shape[-2]):
        d = disp[..., i, :]
        moving = d.norm(dim=-1) > eps
        heading = torch.where(moving, torch.atan2(d[..., 1], d[..., 0]), heading)
        headings.append(heading)
    poses = torch.cat([waypoints, torch.stack(headings, -1)[..., None]], -1)  # (..., T, 3)
    previous = torch.cat([torch.zeros_like(poses[..., :1, :]), poses[..., :-1, :]], -2)
    return A.relative_pose(previous, poses)


def policy_steps(sample, n: int) -> tuple[torch.Tensor | None, torch.Tensor]:
    """A policy's ``n`` samples -> (waypoints (n, T, 2) or None, metric per-step actions (n, T, 3)).

    Policies return metric waypoints in the start frame (NoMaD) or metric steps (n, T, 3) directly."""
    sample = torch.as_tensor(sample).float().cpu()
    if sample.dim() != 3 or sample.shape[0] != n or sample.shape[-1] not in (2, 3):
        raise ValueError(f"the policy must return (n={n}, T, 2) metric waypoints or (n, T, 3) metric steps, "
                         f"got {tuple(sample.shape)}")
    if sample.shape[-1] == 2:
        return sample, waypoints_to_steps(sample)
    return None, sample
