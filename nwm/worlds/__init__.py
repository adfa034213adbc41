"""The embedded procedural world (docs/design.md, The embedded world): maps, a batched renderer, exploration trajectories and
datasets in the NWM trajectory-folder format, with the ground truth at any pose (the oracle).

Oracle: ``render(world_map, poses)`` -> uint8 (B, 64, 64, 3) frames from poses (x, y, yaw) [m, rad].
Camera: level pinhole, horizontal field of view ``FOV_DEG`` = 90 deg, eye ``EYE_HEIGHT`` = 0.5 m
above the floor; walls and pillars ``WALL_HEIGHT`` = 2 m; ``Camera`` describes a frame's camera.
Time: ``FPS`` = 4 frames per second, ``METRIC_WAYPOINT_SPACING`` = 0.25 m per frame (RECON's).
Maps: ``make_map(family, seed)``; train and held-out maps are disjoint by seed (``split_of``).
Physics: ``move(world_map, pose, target)`` / ``move_along`` step a pose as a robot with a bumper (``ROBOT_RADIUS``):
it stops at or slides along walls, solids, pillars and the map's bounds; live drive, the truth of a rollout and
navigation all move through it.
"""
from nwm.worlds.dataset import make_dataset, map_for_trajectory
from nwm.worlds.explore import FPS, METRIC_WAYPOINT_SPACING, ROBOT_RADIUS, approach_poses, explore
from nwm.worlds.maps import (FAMILIES, HELDOUT_SEEDS, PALETTE, TRAIN_SEEDS, WorldMap, make_map,
                             split_of)
from nwm.worlds.physics import Moved, move, move_along
from nwm.worlds.render import (DATASET_SUPERSAMPLE, EYE_HEIGHT, FOV_DEG, IMAGE_SIZE, WALL_HEIGHT, Camera,
                               cast_columns, render, render_depth)

CAMERA = Camera()  # the default 64x64 camera of the embedded world's datasets

__all__ = [
    "CAMERA", "Camera", "DATASET_SUPERSAMPLE", "EYE_HEIGHT", "FAMILIES", "FOV_DEG", "FPS", "HELDOUT_SEEDS", "IMAGE_SIZE",
    "METRIC_WAYPOINT_SPACING", "Moved", "PALETTE", "ROBOT_RADIUS", "TRAIN_SEEDS", "WALL_HEIGHT", "WorldMap",
    "approach_poses", "cast_columns", "explore", "make_dataset", "make_map", "map_for_trajectory", "move",
    "move_along", "render", "render_depth", "split_of",
]
