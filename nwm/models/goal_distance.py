"""Goal distance: where the goal is seen from a view, read off two latents — a learned planning energy.

    candidate latent (B, C, h, w), goal latent (B, C, h, w)      (the autoencoder's scaled latents)
      -> [candidate | goal | goal - candidate]       (B, 3C, h, w)
      -> conv blocks at h/2, h/2, h/4, h/8            (width w, 2w, 2w, 4w)
      -> MLP -> (dx, dy, sin dyaw, cos dyaw)          (B, 4)

The output is the goal's pose in the candidate's frame: (dx, dy) in metres, x forward and y left, and the
yaw turn to face as the goal does. Its planning use is the length of (dx, dy): how far the candidate's end
stands from the goal, which is what the navigation metrics (ATE, final position) score.

Why a network: pixel and latent similarities follow the pose only loosely (a 10 degree turn moves every
pixel, a step forward few), so a search that maximises them is drawn to poses that look alike rather than to
poses that are near. Trained on pairs of views with known relative poses (``nwm.train.goal_distance``), this
reads the geometry instead. It is an energy, not a policy: it never sees the actions, only the frames the
world model imagines and the goal image.

Pure torch (docs/design.md, Layout): the training data, loss and loop live in :mod:`nwm.train.goal_distance`.
"""
from __future__ import annotations

import torch
import torch.nn as nn


def conv_block(c_in: int, c_out: int, stride: int) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(c_in, c_out, 3, stride, 1), nn.GroupNorm(8, c_out), nn.SiLU())


class GoalDistance(nn.Module):
    def __init__(self, latent_channels: int = 4, latent_size: int = 16, width: int = 64, hidden: int = 256):
        super().__init__()
        if latent_size % 8:
            raise ValueError(f"the latent size must be a multiple of 8 (three stride-2 blocks), got {latent_size}")
        self.latent_channels, self.latent_size, self.width, self.hidden = latent_channels, latent_size, width, hidden
        w = width
        self.features = nn.Sequential(
            conv_block(3 * latent_channels, w, 2), conv_block(w, 2 * w, 1),  # (B, 2w, h/2, w/2)
            conv_block(2 * w, 2 * w, 2), conv_block(2 * w, 4 * w, 2),        # (B, 4w, h/8, w/8)
        )
        self.head = nn.Sequential(nn.Flatten(), nn.Linear(4 * w * (latent_size // 8) ** 2, hidden), nn.SiLU(),
                                  nn.Linear(hidden, 4))

    def config(self) -> dict:
        return {"latent_channels": self.latent_channels, "latent_size": self.latent_size, "width": self.width,
                "hidden": self.hidden}

    def forward(self, candidate: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
        """(B, C, h, w) each (the goal may have batch 1) -> (B, 4): dx, dy [m], sin and cos of dyaw."""
        goal = goal.expand_as(candidate)
        return self.head(self.features(torch.cat([candidate, goal, goal - candidate], 1)))

    @torch.no_grad()
    def distance(self, candidate: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
        """How far [m] the goal stands from each candidate's view: (B,)."""
        return self(candidate.float(), goal.float())[:, :2].norm(dim=1)


def pose_target(relative_pose: torch.Tensor) -> torch.Tensor:
    """The regression target of relative poses (B, 3) = (dx, dy [m], dyaw [rad]): (B, 4) dx, dy, sin, cos."""
    yaw = relative_pose[:, 2:]
    return torch.cat([relative_pose[:, :2], torch.sin(yaw), torch.cos(yaw)], 1)
