"""The Draw tab: what a ground click adds, waypoint editing, the speed; and what is drawn on the ground
(the start, the waypoints, the path and its frames, the goal, the forbidden zones)."""
from __future__ import annotations

import math

import numpy as np

from server.scene import draw
from server.scene.base import ViewBase

CLICK_MODES = ["waypoint", "start", "goal", "forbidden zone", "forbidden circle"]


class DrawTab(ViewBase):
    def build_draw_tab(self) -> None:
        gui, ex = self.client.gui, self.explorer
        self.n_waypoint_handles = -1

        dd_click = gui.add_dropdown("Click adds", CLICK_MODES, initial_value="waypoint")

        @dd_click.on_update
        @self.guarded
        def _(event) -> None:
            self.click_mode = dd_click.value

        @gui.add_button("Undo waypoint").on_click
        @self.guarded
        def _(event) -> None:
            ex.delete_waypoint(self.ws)

        num_del = gui.add_number("Waypoint #", 0, min=0, max=255, step=1)

        @gui.add_button("Delete waypoint #").on_click
        @self.guarded
        def _(event) -> None:
            ex.delete_waypoint(self.ws, int(num_del.value))

        @gui.add_button("Clear path").on_click
        @self.guarded
        def _(event) -> None:
            ex.set_waypoints(self.ws, [])

        self.sl_speed = gui.add_slider("Speed (x 0.25 m/frame)", 0.2, 3.0, 0.1, 1.0)

        @self.sl_speed.on_update
        @self.guarded
        def _(event) -> None:
            ex.set_speed(self.ws, float(self.sl_speed.value))

        self.md_path = gui.add_markdown("Click on the ground to add waypoints.")

    def sync_draw(self) -> None:
        self.sl_speed.value = float(self.ws.speed)

    def on_waypoints(self, data: dict) -> None:
        if data.get("reason") != "move" or self.n_waypoint_handles != len(self.ws.waypoints):
            self.draw_waypoints()  # a drag moves its own handle: redraw only when the handles change
        self.draw_path()

    def draw_start(self) -> None:
        draw.draw_start(self.client.scene, self.ws.start)

    def draw_goal(self) -> None:
        draw.draw_goal(self.client.scene, self.ws.goal)

    def draw_forbidden(self) -> None:
        draw.draw_forbidden(self.client.scene, self.ws.forbidden, self.ws.circles)

    def draw_waypoints(self) -> None:
        sc, ws, ex = self.client.scene, self.ws, self.explorer
        sc.remove_by_name("/waypoints")
        self.n_waypoint_handles = len(ws.waypoints)
        for i, xy in enumerate(ws.waypoints):
            ctrl = draw.draw_waypoint(sc, i, xy)

            def moved(event, i=i, ctrl=ctrl):
                if self.syncing:
                    return
                p = ctrl.position
                try:
                    ex.move_waypoint(ws, i, (float(p[0]), float(p[1])))
                except Exception:  # noqa: BLE001 - a refused move is dropped; the next drag counts
                    pass
            ctrl.on_update(moved)

    def draw_path(self) -> None:
        ws = self.ws
        preview = self.explorer.path_preview(ws)
        poses = np.asarray(preview.poses).reshape(-1, 3)
        bad = preview.violations
        draw.draw_path(self.client.scene, [list(ws.start[:2])] + [list(w) for w in ws.waypoints], poses, bad,
                       preview.walls)
        n = len(poses)
        rows = "  \n".join(f"{i}: dx {s[0]:+.2f} dy {s[1]:+.2f} m, dyaw {math.degrees(s[2]):+.0f}° → a = "
                           f"({a[0]:+.2f}, {a[1]:+.2f}, {a[2]:+.2f})"
                           for i, (s, a) in enumerate(zip(preview.steps[:6], preview.actions[:6])))
        self.md_path.content = (f"{len(ws.waypoints)} waypoints → **{n} frames** at "
                                f"{self.explorer.engine.spacing * ws.speed:.2f} m/frame.  \n{rows}"
                                + ("  \n…" if n > 6 else "")
                                + (f"  \n⚠ {len(bad)} frames inside a forbidden zone (red)" if bad else "")
                                + (f"  \n⚠ {preview.wall_warning}" if preview.walls else ""))
        self.update_cost()
