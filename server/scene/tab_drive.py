"""The Drive tab: step the world model live with one action at a time; the drive's camera in the scene
and its last imagined frame beside the truth."""
from __future__ import annotations

import math

import numpy as np

from server.scene import draw
from server.scene.base import ViewBase


def _world_notes(last, collisions: int) -> str:
    """What the world did to the last step (cut to its speed, stopped by a wall), as markdown lines."""
    notes = []
    if last.capped:
        notes.append(f"move cut to {last.max_move_m:.2f} m: the world's speed over {last.seconds:.2f} s")
    if last.collided:
        notes.append("**bumped a wall**")
    if collisions:
        notes.append(f"{collisions} collision{'s' if collisions > 1 else ''} so far")
    return "".join("  \n" + n for n in notes)


class DriveTab(ViewBase):
    def build_drive_tab(self) -> None:
        gui, ex = self.client.gui, self.explorer
        sl_dx = gui.add_slider("dx (m/step)", -0.5, 1.0, 0.05, 0.25)
        sl_dy = gui.add_slider("dy (m/step)", -0.5, 0.5, 0.05, 0.0)
        sl_dyaw = gui.add_slider("dyaw (deg/step)", -45, 45, 1, 15)
        sl_k = gui.add_slider("Time shift (frames)", 1, 8, 1, 1)

        def drive_button(label: str, action) -> None:
            """A button that drives one step with ``action()`` = (dx, dy, dyaw) read from the sliders."""
            @gui.add_button(label).on_click
            @self.guarded
            def _(event) -> None:
                ex.drive_step(self.ws, *action(), int(sl_k.value))
        drive_button("Forward (dx)", lambda: (float(sl_dx.value), 0.0, 0.0))
        drive_button("Turn left (dyaw)", lambda: (0.0, 0.0, abs(float(sl_dyaw.value))))
        drive_button("Turn right (-dyaw)", lambda: (0.0, 0.0, -abs(float(sl_dyaw.value))))
        drive_button("Step (dx, dy, dyaw)", lambda: (float(sl_dx.value), float(sl_dy.value), float(sl_dyaw.value)))

        @gui.add_button("Reset drive at start").on_click
        @self.guarded
        def _(event) -> None:
            ex.drive_reset(self.ws)

        self.img_drive = gui.add_image(np.zeros((64, 128, 3), np.uint8), label="imagined | truth")
        self.md_drive = gui.add_markdown("")

    def draw_drive(self) -> None:
        st = self.ws.drive
        if st is None:
            return
        last = st.last
        draw.draw_drive_camera(self.client.scene, st.pose, last.frame if last else st.context[-1],
                               bumped=bool(last and last.collided))
        if not last:
            return
        self.img_drive.image = draw.tiles_x3([last.frame] + ([last.truth] if last.truth is not None else []))
        a, m = last.action, last.metric
        met = last.metrics
        self.md_drive.content = (f"t = {last.t}: action (dx {m[0]:+.2f} m, dy {m[1]:+.2f} m, dyaw "
                                 f"{math.degrees(m[2]):+.0f}°) → model ({a[0]:+.2f}, {a[1]:+.2f}, {a[2]:+.2f})  \n"
                                 f"latency **{last.latency_ms:.0f} ms**"
                                 + (f", PSNR {met['psnr']:.1f} dB" if met else "") + _world_notes(last, st.collisions))
