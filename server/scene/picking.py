"""Clicks in the 3D scene: on a clickable node (a frustum, a candidate's end), or on the ground, where
the Draw tab's "Click adds" mode decides what the click adds."""
from __future__ import annotations

import math
import time

import numpy as np

from server.errors import ExplorerError
from server.scene.base import ViewBase

MIN_ZONE_SIZE = 0.05  # metres: a smaller drawn zone is a double click
NODE_CLICK_S = 1.0    # a ground click this soon after a node click at the same screen point is that click


def ground_hit(ray_origin, ray_direction) -> tuple[float, float] | None:
    """Where a click's ray meets the ground (z = 0) in front of the camera, if it does."""
    o, d = np.asarray(ray_origin, float), np.asarray(ray_direction, float)
    if abs(d[2]) < 1e-9:
        return None
    t = -o[2] / d[2]
    if t <= 0:
        return None
    x, y = (o + t * d)[:2]
    return float(x), float(y)


class Picking(ViewBase):
    click_mode = "waypoint"
    zone_corner: tuple[float, float] | None = None    # the first click of a two-click zone
    last_node_click: tuple[float, tuple | None] = (0.0, None)

    def clickable(self, handle, action) -> None:
        """Make a scene node clickable; the same click is then not also taken as a ground click."""
        def clicked(event):
            self.last_node_click = (time.time(), tuple(np.round(event.screen_pos, 4)) if event.screen_pos else None)
            try:
                action()
            except Exception as e:  # noqa: BLE001
                self.notify("Cannot do that", str(e), error=True)
        try:
            handle.on_click(clicked)
        except Exception:  # noqa: BLE001 - not every node kind is clickable
            pass

    def was_node_click(self, screen_pos) -> bool:
        t, pos = self.last_node_click
        return time.time() - t < NODE_CLICK_S and pos is not None and screen_pos is not None and \
            np.allclose(pos, np.round(screen_pos, 4), atol=2e-3)

    def on_ground(self, x: float, y: float) -> None:
        ex, ws = self.explorer, self.ws
        mode = self.click_mode
        if mode == "waypoint":
            ex.add_waypoint(ws, (x, y))
        elif mode == "start":
            ex.set_start(ws, (x, y, float(ws.start[2])))
        elif mode == "goal":
            last = np.array([x, y]) - (np.asarray(ws.waypoints[-1]) if ws.waypoints else ws.start[:2])
            ex.set_goal(ws, [x, y, math.atan2(last[1], last[0])])
        elif mode in ("forbidden zone", "forbidden circle"):
            self.on_zone_click(mode, x, y)

    def on_zone_click(self, mode: str, x: float, y: float) -> None:
        """Two clicks: a rectangle's corner and its opposite, or a circle's centre and a point on its edge."""
        with self.lock:  # clicks arrive on threads
            first, self.zone_corner = self.zone_corner, (None if self.zone_corner else (x, y))
        if first is None:
            self.notify(mode.capitalize(), "Now click the opposite corner." if mode == "forbidden zone"
                        else "Now click a point on its edge.")
            return
        x0, y0 = first
        rect = [min(x0, x), min(y0, y), max(x0, x), max(y0, y)]
        radius = math.hypot(x - x0, y - y0)
        size = min(rect[2] - rect[0], rect[3] - rect[1]) if mode == "forbidden zone" else radius
        if size <= MIN_ZONE_SIZE:
            return  # a double click, not a zone
        try:
            if mode == "forbidden zone":
                self.explorer.add_forbidden(self.ws, rect=rect)
            else:
                self.explorer.add_forbidden(self.ws, circle=[x0, y0, radius])
        except ExplorerError as e:
            self.notify(mode.capitalize(), str(e), error=True)
