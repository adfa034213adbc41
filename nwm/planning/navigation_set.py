"""The navigation evaluation set (docs/design.md: CEM planning, Evaluation sets): which examples the
planning protocol runs on, and the dataset that serves them.

Candidates come from :func:`nwm.data.datasets.build_eval_index` (start 3, stride 8), or the official
predefined navigation_eval.pkl; the paper's rule keeps the ``n`` that moving straight forward predicts
worst (:func:`least_forward_predictable`), since forward motion otherwise dominates. The rule scores
with the trajectory metrics (:func:`nwm.metrics.trajectory.ate`), so it lives here, above both the
data and the metrics.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np
import torch

from nwm.data import actions
from nwm.data.datasets import EvalDataset, EvalEntry, TrajectorySplit, build_eval_index
from nwm.data.transforms import to_tensor
from nwm.metrics.trajectory import ate


def forward_prediction_error(waypoints: np.ndarray) -> float:
    """ATE (RMSE) of the forward-only guess for ``waypoints`` (T, >=2) given in the start frame.

    The guess moves straight ahead by the true path length at each step, so only the direction is
    wrong: a straight path scores 0, a turning one more the more it turns. (It selects the navigation set;
    the Forward row reported on it, ``navigation_eval.forward_baseline``, drives at the nominal speed of
    one spacing per frame instead, so it is also wrong about speed.)
    """
    xy = waypoints[:, :2]
    path = np.cumsum(np.linalg.norm(np.diff(xy, axis=0, prepend=np.zeros((1, 2))), axis=1))  # (T,)
    forward = np.stack([path, np.zeros_like(path)], 1)
    return float(ate(forward, xy))


def planning_waypoints(split: TrajectorySplit, entry: EvalEntry, goal_offset: int) -> np.ndarray:
    """Poses of frames curr+1..curr+goal_offset relative to curr_time: (T, 3), dx dy in spacing units."""
    poses = split.poses[entry.traj_name]
    future = poses[entry.curr_time + 1:entry.curr_time + goal_offset + 1]  # (T, 3)
    return actions.to_spacing_units(actions.relative_pose(poses[entry.curr_time], future), split.spacing)


def least_forward_predictable(split: TrajectorySplit, entries: Sequence[EvalEntry], n: int,
                              goal_offset: int = 8) -> list[EvalEntry]:
    """The paper's navigation-set rule: keep the ``n`` entries that moving forward predicts worst.

    Ties keep index order; the result is in index order.
    """
    errors = np.array([forward_prediction_error(planning_waypoints(split, e, goal_offset)) for e in entries])
    keep = np.sort(np.argsort(-errors, kind="stable")[:n])
    return [entries[i] for i in keep]


class PlanningEvalDataset(EvalDataset):
    """Goal-conditioned navigation examples (docs/reference.md, CEM planning): reach the frame ``goal_offset`` frames ahead.

    Without a predefined index (the official navigation_eval.pkl), candidates come from
    :func:`~nwm.data.datasets.build_eval_index` (start 3, stride 8) and the paper's rule picks the ``n``
    that moving straight forward predicts worst (:func:`least_forward_predictable`).

    Item: context (ctx, 3, S, S), goal (3, S, S) the frame at curr+goal_offset, gt_waypoints (T, 3) the
    poses of frames curr+1..curr+T relative to curr_time, (dx, dy) in waypoint-spacing units plus wrapped
    dyaw (the official gt_actions, what ATE/RPE compare with), gt_steps (T, 3) each step relative to the
    previous one in the same units, goal_pose (3,) = gt_waypoints[-1], forward_error () the example's
    forward-only ATE, context_poses (ctx, 3), target_poses (T, 3) world poses, traj_name, curr_time.
    """

    def __init__(self, split: TrajectorySplit, index: Sequence[EvalEntry] | None = None, *,
                 goal_offset: int = 8, context_size: int = 4, n: int | None = 100):
        self.goal_offset = goal_offset
        if index is None:
            index = build_eval_index(split, goal_offset, context_size=context_size,
                                     goal_offsets=(goal_offset, goal_offset))
            if n is not None:
                index = least_forward_predictable(split, index, n, goal_offset)
        super().__init__(split, index, context_size, goal_offset)

    def __getitem__(self, i: int) -> dict:
        entry = self.index[i]
        poses = self.split.poses[entry.traj_name]
        path = poses[entry.curr_time:entry.curr_time + self.goal_offset + 1]  # (T+1, 3), path[0] = curr
        waypoints = planning_waypoints(self.split, entry, self.goal_offset)
        item = self._window(entry.traj_name, entry.curr_time)
        item.update(
            goal=to_tensor(self.split.frames.frames(entry.traj_name, [entry.curr_time + self.goal_offset])[0]),
            gt_waypoints=torch.from_numpy(waypoints),
            gt_steps=torch.from_numpy(
                actions.to_spacing_units(actions.relative_pose(path[:-1], path[1:]), self.split.spacing)),
            goal_pose=torch.from_numpy(waypoints[-1]),
            forward_error=torch.tensor(forward_prediction_error(waypoints)),
            target_poses=torch.from_numpy(path[1:]),
        )
        return item
