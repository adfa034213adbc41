"""Trajectory errors of the official planning evaluation (docs/reference.md, Trajectory metrics): ATE, RPE, and
the final position / yaw errors to the goal.

The official code scores each plan with the ``evo`` library: predicted and true trajectories of T poses
(T = 8; the origin pose is NOT included), positions (x, y, 0), no alignment, no scale correction, stat
RMSE. Units are whatever the positions are in (the official ones are waypoint-spacing units).

Orientation. evo's RPE compares relative motions expressed in the frame of the first pose of each pair:
E_i = (Q_i⁻¹ Q_{i+1})⁻¹ (P_i⁻¹ P_{i+1}), error ‖trans(E_i)‖ = ‖R(yaw_pred_i)ᵀ Δp_pred − R(yaw_gt_i)ᵀ Δp_gt‖.
The official code gives every pose one constant orientation, so this reduces to ‖Δp_pred − Δp_gt‖;
that is the default here (``use_yaw=False``). ``use_yaw=True`` uses the poses' yaws: the SE(2) RPE,
which also counts a heading error as a motion error. ATE is the same either way (evo's translation APE
compares positions only).

Shapes: trajectories (..., T, 2) or (..., T, 3) as (x, y[, yaw]); goals (..., 2) or (..., 3); each
metric returns (...), one value per trajectory.
"""
from __future__ import annotations

import numpy as np

from nwm.data.actions import relative_pose, wrap_angle


def _trajectories(pred, gt) -> tuple[np.ndarray, np.ndarray]:
    pred, gt = np.asarray(pred, dtype=np.float64), np.asarray(gt, dtype=np.float64)
    if pred.shape != gt.shape or pred.ndim < 2 or pred.shape[-1] not in (2, 3):
        raise ValueError("expected predicted and true trajectories of the same shape (..., T, 2) or "
                         f"(..., T, 3), got {pred.shape} and {gt.shape}")
    return pred, gt


def _rmse(errors: np.ndarray) -> np.ndarray:
    # (..., K) per-pose error norms -> (...)
    return np.sqrt(np.mean(errors ** 2, axis=-1))


def ate(pred, gt) -> np.ndarray:
    """Absolute trajectory error: RMSE over the T poses of ‖p_pred − p_gt‖, (...)."""
    pred, gt = _trajectories(pred, gt)
    return _rmse(np.linalg.norm(pred[..., :2] - gt[..., :2], axis=-1))


def _step_motions(poses: np.ndarray) -> np.ndarray:
    # (..., T, 3) -> (..., T-1, 2): the displacement from pose i to i+1 in the frame of pose i.
    return relative_pose(poses[..., :-1, :], poses[..., 1:, :])[..., :2]


def rpe(pred, gt, use_yaw: bool = False) -> np.ndarray:
    """Relative pose error, translation part, delta 1 frame: RMSE over the T−1 consecutive pairs, (...).

    ``use_yaw=False`` (official): constant orientation, ‖(p_{i+1} − p_i)_gt − (p_{i+1} − p_i)_pred‖.
    ``use_yaw=True``: each displacement in its own pose's frame (needs (..., T, 3) with yaw).
    """
    pred, gt = _trajectories(pred, gt)
    if pred.shape[-2] < 2:
        raise ValueError(f"RPE needs at least 2 poses per trajectory, got {pred.shape[-2]}")
    if use_yaw:
        if pred.shape[-1] != 3:
            raise ValueError("rpe(use_yaw=True) needs poses (..., T, 3) with yaw")
        pred_poses, gt_poses = pred, gt
    else:
        zero_yaw = np.zeros(pred.shape[:-1] + (1,))
        pred_poses = np.concatenate([pred[..., :2], zero_yaw], axis=-1)
        gt_poses = np.concatenate([gt[..., :2], zero_yaw], axis=-1)
    errors = _step_motions(pred_poses) - _step_motions(gt_poses)
    return _rmse(np.linalg.norm(errors, axis=-1))


def pos_diff_norm(pred, goal) -> np.ndarray:
    """‖final predicted position − goal position‖: pred (..., T, 2|3), goal (..., 2|3) -> (...)."""
    pred, goal = np.asarray(pred, dtype=np.float64), np.asarray(goal, dtype=np.float64)
    return np.linalg.norm(pred[..., -1, :2] - goal[..., :2], axis=-1)


def yaw_diff_norm(pred, goal) -> np.ndarray:
    """|wrap(final predicted yaw − goal yaw)| in radians: pred (..., T, 3), goal (..., 3) -> (...)."""
    pred, goal = np.asarray(pred, dtype=np.float64), np.asarray(goal, dtype=np.float64)
    if pred.shape[-1] != 3 or goal.shape[-1] != 3:
        raise ValueError(f"yaw_diff_norm needs poses with yaw (..., 3), got {pred.shape} and {goal.shape}")
    return np.abs(wrap_angle(pred[..., -1, 2] - goal[..., 2]))


def planning_metrics(pred, gt, goal=None) -> dict[str, float]:
    """The official planning JSON's averages over a batch: ``ate``, ``rpe_trans``, ``pos_diff_norm`` and,
    with yaw, ``yaw_diff_norm``. ``goal`` defaults to the last true pose (the official goal is the
    frame at the end of the true trajectory)."""
    pred, gt = _trajectories(pred, gt)
    goal = gt[..., -1, :] if goal is None else goal
    out = {"ate": ate(pred, gt).mean(), "rpe_trans": rpe(pred, gt).mean(),
           "pos_diff_norm": pos_diff_norm(pred, goal).mean()}
    if pred.shape[-1] == 3 and np.shape(goal)[-1] == 3:
        out["yaw_diff_norm"] = yaw_diff_norm(pred, goal).mean()
    return {k: float(v) for k, v in out.items()}
