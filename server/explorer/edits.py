"""Workspace edits: the one owner of a workspace's state. The routers and the viser scene change a
workspace only through these (each takes the lock, checks the bounds and emits the event)."""
from __future__ import annotations

import secrets
from typing import Optional

import numpy as np
from pydantic import ValidationError

from nwm.data import actions as A
from server.errors import ExplorerError
from server.schemas import MAX_WAYPOINTS, MAX_ZONES, Circle, DatasetRef, Rect, SamplerSettings
from server.sources import get_map
from server.workspace import Workspace

MAP_FAMILIES = ("rooms", "yard", "maze")   # a dataset's map a workspace can switch to


def check_room(world_map, pose, what: str) -> None:
    """422 unless the robot fits at ``pose``: outside every wall and solid, ROBOT_RADIUS from walls and bounds."""
    from nwm.worlds import ROBOT_RADIUS
    from nwm.worlds.physics import clearance
    xy = np.asarray(pose, np.float64)[:2]
    room = float(clearance(world_map, xy))
    if world_map.inside_solid(xy) or room <= 0:
        raise ExplorerError(422, f"The {what} ({xy[0]:.2f}, {xy[1]:.2f}) is inside a wall or a solid, or off the "
                                 "map: pick a point in the open.")
    if room < ROBOT_RADIUS:
        raise ExplorerError(422, f"The {what} ({xy[0]:.2f}, {xy[1]:.2f}) is {room:.2f} m from a wall: the robot needs "
                                 f"{ROBOT_RADIUS:.2f} m of room; pick a point further from it.")


def validated(schema, **fields):
    """``schema(**fields)``, its validation errors a 422 with their messages."""
    try:
        return schema(**fields)
    except ValidationError as e:
        raise ExplorerError(422, "; ".join(err["msg"] for err in e.errors())) from None


class WorkspaceEdits:
    """The explorer's workspace edits (a mixin of :class:`server.explorer.Explorer`)."""

    @staticmethod
    def place_start(ws: Workspace, seed: int) -> None:
        m = get_map(ws.family, ws.seed)
        ws.start = m.sample_free_poses(1, np.random.default_rng([ws.seed, seed]), clearance=0.6)[0]

    @staticmethod
    def _forget_paths(ws: Workspace) -> list[str]:
        """Forget what belonged to the last map or start; returns what of it a person had set, in words (the
        ``world`` event says it, so that nothing is dropped silently)."""
        zones = len(ws.forbidden) + len(ws.circles)
        cleared = ([f"the drawn path ({len(ws.waypoints)} waypoints)"] if ws.waypoints else []) + \
            (["the goal"] if ws.goal is not None else []) + \
            ([f"{zones} forbidden zone{'s' if zones > 1 else ''}"] if zones else [])
        ws.waypoints, ws.rollout_id, ws.rank_id, ws.plan_id, ws.drive, ws.goal = [], None, None, None, None, None
        ws.forbidden, ws.circles, ws.use_upload = [], [], False
        return cleared

    def set_world(self, ws: Workspace, family: str, seed: int) -> None:
        get_map(family, int(seed))
        with ws.lock:
            ws.family, ws.seed = family, int(seed)
            cleared = self._forget_paths(ws)
            ws.dataset = None
            self.place_start(ws, seed=0)
        ws.emit("world", family=family, seed=int(seed), cleared=cleared)

    def set_dataset_start(self, ws: Workspace, ref: DatasetRef) -> DatasetRef:
        """Start from frame ``t`` of a dataset trajectory: its recorded frames are the context, its pose the
        start; a dataset that carries its map also switches the workspace to that map (the truth is then
        the oracle's render), otherwise the truth is the nearest recorded frame."""
        ref = DatasetRef(name=ref.name, traj=ref.traj, t=ref.t)
        dh = self.engine.datasets
        pose = dh.start_pose(ref, self.engine.image_size)
        world = dh.world_of(ref)
        with ws.lock:
            if world is not None and world.family in MAP_FAMILIES and 0 <= int(world.seed) < 2_000_000:
                ws.family, ws.seed = world.family, int(world.seed)
            cleared = self._forget_paths(ws)
            ws.dataset = ref
            ws.start = np.asarray(pose, np.float64)
        ws.emit("world", family=ws.family, seed=int(ws.seed), dataset=ws.dataset_json(), cleared=cleared)
        if world is None:
            self.meter_on(ws)   # its truth is only the nearest recorded frame: the meter is the word on a frame
        return ref

    def meter_on(self, ws: Workspace) -> None:
        """Where there is no truth (a dataset without a map, an uploaded image), roll out with the hallucination
        meter's samples (the hosted model's calibrated S) unless the workspace already samples more than one."""
        from server.meter import DEFAULT_SAMPLES, calibration_for
        if ws.settings.samples < 2:
            calibration = calibration_for(self.engine.card.get("name", ""))
            self.update_settings(ws, samples=calibration.samples if calibration else DEFAULT_SAMPLES)

    def clear_dataset(self, ws: Workspace) -> None:
        with ws.lock:
            if ws.dataset is None:
                return
            ws.dataset, ws.waypoints, ws.rollout_id, ws.drive = None, [], None, None
            self.place_start(ws, seed=0)
        ws.emit("world", family=ws.family, seed=int(ws.seed))

    def random_start(self, ws: Workspace) -> None:
        with ws.lock:
            ws.dataset, ws.drive = None, None      # a map pose now, not a dataset frame; the drive starts here
            self.place_start(ws, seed=secrets.randbelow(1 << 30))
        ws.emit("start", start=ws.start.tolist())

    def set_start(self, ws: Workspace, pose) -> None:
        """A pose on the workspace's map; one inside a wall or a solid, off the map or with less room than the
        robot's radius is refused (422), as the robot could not stand there."""
        pose = np.asarray(pose, np.float64)
        pose[2] = A.wrap_angle(pose[2])
        check_room(get_map(ws.family, ws.seed), pose, "start")
        with ws.lock:
            ws.start = pose
            ws.dataset = None      # a map pose now, not a dataset frame
            ws.drive = None        # the live drive starts again from here
        ws.emit("start", start=pose.tolist())

    def set_goal(self, ws: Workspace, pose) -> None:
        """The planning goal, (x, y, yaw); None clears it."""
        with ws.lock:
            ws.goal = None if pose is None else np.asarray(pose, np.float64)
        ws.emit("goal", goal=None if ws.goal is None else ws.goal.tolist())

    def set_speed(self, ws: Workspace, speed: float) -> None:
        with ws.lock:
            ws.speed = float(speed)
        ws.emit("waypoints", reason="speed", count=len(ws.waypoints))

    def set_upload(self, ws: Workspace, upload_id: str) -> None:
        if self.engine.uploads.get(upload_id) is None:
            raise ExplorerError(404, f"No uploaded image {upload_id!r}.")
        with ws.lock:
            ws.upload_id = upload_id

    def use_upload(self, ws: Workspace, use: bool) -> None:
        with ws.lock:
            ws.use_upload = bool(use and ws.upload_id)
        ws.emit("source", use_upload=ws.use_upload)
        if ws.use_upload:
            self.meter_on(ws)   # one image, no truth anywhere

    def set_preset(self, ws: Workspace, preset: Optional[str]) -> None:
        """The constraint preset the workspace plans under (None: none), which the page and the scene show."""
        names = [] if self.planner is None else [p["name"] for p in self.planner.presets()]
        if preset is not None and preset not in names:
            raise ExplorerError(422, f"Unknown constraint preset {preset!r}; choose one of {names} (or none).")
        with ws.lock:
            ws.preset = preset
        ws.emit("preset", preset=preset)

    # ------------------------------------------------------------------ the drawn path
    def add_waypoint(self, ws: Workspace, xy) -> None:
        with ws.lock:
            if len(ws.waypoints) >= MAX_WAYPOINTS:
                raise ExplorerError(422, f"at most {MAX_WAYPOINTS} waypoints")
            ws.waypoints.append([float(xy[0]), float(xy[1])])
        ws.emit("waypoints", reason="add", count=len(ws.waypoints))

    def move_waypoint(self, ws: Workspace, i: int, xy) -> None:
        with ws.lock:
            if not 0 <= i < len(ws.waypoints):
                raise ExplorerError(404, f"no waypoint #{i} (there are {len(ws.waypoints)})")
            ws.waypoints[i] = [float(xy[0]), float(xy[1])]
        ws.emit("waypoints", reason="move", index=i, count=len(ws.waypoints))

    def delete_waypoint(self, ws: Workspace, i: int | None = None) -> None:
        with ws.lock:
            if not ws.waypoints:
                raise ExplorerError(404, "there are no waypoints to delete")
            i = len(ws.waypoints) - 1 if i is None else i
            if not 0 <= i < len(ws.waypoints):
                raise ExplorerError(404, f"no waypoint #{i} (there are {len(ws.waypoints)})")
            ws.waypoints.pop(i)
        ws.emit("waypoints", reason="delete", index=i, count=len(ws.waypoints))

    def set_waypoints(self, ws: Workspace, waypoints) -> None:
        self.show_path(ws, waypoints, "set")

    def show_path(self, ws: Workspace, waypoints, reason: str) -> None:
        """Replace the drawn path (by the user, or by a replay or a planned candidate: ``reason``)."""
        with ws.lock:
            ws.waypoints = [[float(p[0]), float(p[1])] for p in waypoints]
        ws.emit("waypoints", reason=reason, count=len(ws.waypoints))

    # ------------------------------------------------------------------ forbidden zones
    def set_forbidden(self, ws: Workspace, rects: list[list[float]], circles: list[list[float]]) -> None:
        """Replace the workspace's forbidden rectangles [xmin, ymin, xmax, ymax] and circles [cx, cy, r]."""
        with ws.lock:
            ws.forbidden = [list(map(float, r)) for r in rects]
            ws.circles = [list(map(float, c)) for c in circles]
        ws.emit("forbidden", zones=ws.forbidden, circles=ws.circles)

    def add_forbidden(self, ws: Workspace, rect=None, circle=None) -> None:
        """Add one forbidden rectangle [xmin, ymin, xmax, ymax] or circle [cx, cy, r] (what the scene draws
        with two clicks), held to the bounds the API's schemas put on them."""
        shape = [float(v) for v in (rect if rect is not None else circle)]
        what = "zone" if rect is not None else "circle"
        try:
            if rect is not None:
                Rect(**dict(zip(("xmin", "ymin", "xmax", "ymax"), shape)))
            else:
                Circle(**dict(zip(("x", "y", "radius"), shape)))
        except ValidationError as e:
            raise ExplorerError(422, f"not a forbidden {what}: {e.errors()[0]['msg']}") from None
        with ws.lock:
            shapes = ws.forbidden if rect is not None else ws.circles
            if len(shapes) >= MAX_ZONES:
                raise ExplorerError(422, f"at most {MAX_ZONES} forbidden {what}s")
            shapes.append(shape)
        ws.emit("forbidden", zones=ws.forbidden, circles=ws.circles)

    # ------------------------------------------------------------------ knobs and results
    def update_settings(self, ws: Workspace, **changes) -> None:
        """Change some of the workspace's rollout settings (held to SamplerSettings' bounds)."""
        with ws.lock:
            new = validated(SamplerSettings, **(ws.settings.model_dump() | changes))
            changed = new != ws.settings
            ws.settings = new
        if changed:
            ws.emit("settings", settings=new.model_dump())

    def set_frame(self, ws: Workspace, frame: int) -> None:
        with ws.lock:
            result = self.engine.results.get(ws.rollout_id) if ws.rollout_id else None
            n = result.n_pred if result is not None else 0
            frame = int(max(0, min(frame, max(n - 1, 0))))
            if frame == ws.frame:
                return
            ws.frame = frame
        ws.emit("frame", frame=frame)

    def set_planning_result(self, ws: Workspace, kind: str, pid: str) -> None:
        with ws.lock:
            if kind == "rank":
                ws.rank_id = pid
            else:
                ws.plan_id = pid
        ws.emit("rank_done" if kind == "rank" else "plan_done", plan_id=pid)
