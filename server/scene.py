"""The viser scene: the map in 3D, the start pose, click-to-draw waypoints (drag to edit), the path,
frustums along the rollout carrying the imagined frames with the truth beside them, a timeline, live
drive, policy-sample fans and CEM populations, forbidden zones, and the GUI knobs.

One ``ViserServer`` on 127.0.0.1 (ephemeral port) is reverse-proxied under ``/viser/``. Every viser
client is attached to a workspace (``server.workspace``): the page's tab links its iframe's socket
through ``/viser/ws/<workspace>``; a bare client gets a workspace of its own. All drawing is per client
(``client.scene`` / ``client.gui``), so several tabs do not see each other's paths.
"""
from __future__ import annotations

import logging
import math
import threading
import time

import cv2
import numpy as np

from nwm.diffusion import DEFAULT_SAMPLER_KIND, DEFAULT_SAMPLER_STEPS, SAMPLERS, TIMESTEP_SPACINGS
from nwm.worlds.maps import FAMILIES
from server import paths
from server.explorer import RequestError

log = logging.getLogger("nwm.server.scene")

EYE = 0.5
WALL_H = 2.0
MIN_ZONE_SIZE = 0.05  # metres: a smaller drawn zone is a double click
BLOCKS = ["1", "2", "4", "8"]  # predictions per hop offered; past the trained time shifts a rollout warns
MODEL_DEFAULT = "model default"
SPACING_CHOICES = [MODEL_DEFAULT, *TIMESTEP_SPACINGS]  # the sampler's timestep spacing (nwm.diffusion.Sampler)


def spacing_setting(choice: str) -> str | None:
    """The workspace's timestep spacing for a menu choice: None leaves it to the model."""
    return None if choice == MODEL_DEFAULT else choice


def select_value(dropdown, value) -> None:
    """Show a value set through the API even when the dropdown does not offer it (instead of showing
    another one, which the next knob change would push back)."""
    value = str(value)
    if value not in dropdown.options:
        dropdown.options = sorted({*dropdown.options, value}, key=int)
    dropdown.value = value


def yaw_wxyz(yaw: float) -> tuple:
    """Quaternion of a camera looking along ``yaw`` on the ground (OpenCV: +z forward, +y down)."""
    import viser.transforms as tf
    f = np.array([math.cos(yaw), math.sin(yaw), 0.0])
    right = np.array([math.sin(yaw), -math.cos(yaw), 0.0])
    down = np.array([0.0, 0.0, -1.0])
    return tuple(tf.SO3.from_matrix(np.stack([right, down, f], 1)).wxyz)


def z_wxyz(yaw: float) -> tuple:
    return (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2))


def map_mesh(world_map, wall_height: float = WALL_H):
    """One vertex-coloured trimesh of the wall faces, the solid tops and the pillars."""
    import trimesh
    verts, faces, colours = [], [], []

    def quad(p0, p1, rgb, z0=0.0, z1=wall_height):
        base = sum(len(v) for v in verts)
        verts.append(np.array([[p0[0], p0[1], z0], [p1[0], p1[1], z0], [p1[0], p1[1], z1], [p0[0], p0[1], z1]]))
        faces.append(np.array([[0, 1, 2], [0, 2, 3], [0, 2, 1], [0, 3, 2]]) + base)
        colours.append(np.tile(np.append(rgb, 255), (4, 1)))
    for seg, rgb in zip(world_map.segments, world_map.segment_rgb()):
        quad(seg[:2], seg[2:], rgb)
    for x0, y0, x1, y1 in world_map.solids:
        base = sum(len(v) for v in verts)
        verts.append(np.array([[x0, y0, wall_height], [x1, y0, wall_height], [x1, y1, wall_height], [x0, y1, wall_height]]))
        faces.append(np.array([[0, 1, 2], [0, 2, 3]]) + base)
        colours.append(np.tile([70, 70, 70, 255], (4, 1)))
    for (x, y, r), (lo, hi) in zip(world_map.cylinders, world_map.cylinder_rgb()):
        n = 20
        ang = np.linspace(0, 2 * np.pi, n, endpoint=False)
        ring = np.stack([x + r * np.cos(ang), y + r * np.sin(ang)], 1)
        for half, rgb in ((0, lo), (1, hi)):
            z0, z1 = half * wall_height / 2, (half + 1) * wall_height / 2
            for i in range(n):
                quad(ring[i], ring[(i + 1) % n], rgb, z0, z1)
    mesh = trimesh.Trimesh(np.concatenate(verts), np.concatenate(faces), vertex_colors=np.concatenate(colours),
                           process=False)
    return mesh


def plot_curve(values: dict, width: int = 300, height: int = 120, title: str = "") -> np.ndarray:
    """A small line plot (uint8 RGB) of named series {name: (values, colour)} drawn with cv2."""
    img = np.full((height, width, 3), 255, np.uint8)
    pad = 22
    cv2.rectangle(img, (pad, 6), (width - 6, height - pad), (200, 200, 200), 1)
    for name, (vals, colour, lo, hi) in values.items():
        vals = [v for v in vals if v is not None and np.isfinite(v)]
        if not vals:
            continue
        xs = np.linspace(pad, width - 6, max(len(vals), 2))[:len(vals)]
        ys = (height - pad) - (np.clip(vals, lo, hi) - lo) / max(hi - lo, 1e-9) * (height - pad - 6)
        pts = np.stack([xs, ys], 1).round().astype(np.int32)
        cv2.polylines(img, [pts.reshape(-1, 1, 2)], False, colour, 2, cv2.LINE_AA)
        for p in pts:
            cv2.circle(img, tuple(p), 2, colour, -1)
    cv2.putText(img, title, (pad, height - 6), cv2.FONT_HERSHEY_SIMPLEX, 0.35, (40, 40, 40), 1, cv2.LINE_AA)
    return img


class ClientView:
    """What one viser client sees and can do; bound to one workspace at a time."""

    def __init__(self, scene: "ExplorerScene", client, ws):
        self.scene, self.client, self.ws = scene, client, None
        self.explorer = scene.explorer
        self.lock = threading.RLock()
        self.syncing = False
        self.click_mode = "waypoint"
        self.zone_corner = None
        self.n_waypoint_handles = -1
        self.frustums: dict[int, object] = {}
        self.truth_frustums: dict[int, object] = {}
        self.drawn_rollout = None
        self._build_gui()
        self.attach(ws)

    # ------------------------------------------------------------------ binding
    def attach(self, ws) -> None:
        with self.lock:
            if self.ws is not None:
                self.ws.viser_clients.discard(self.client.client_id)
                if self._on_event in self.ws.listeners:
                    self.ws.listeners.remove(self._on_event)
            self.ws = ws
            ws.viser_clients.add(self.client.client_id)
            ws.listeners.append(self._on_event)
            self.redraw_all()

    def detach(self) -> None:
        with self.lock:
            if self.ws is not None:
                self.ws.viser_clients.discard(self.client.client_id)
                if self._on_event in self.ws.listeners:
                    self.ws.listeners.remove(self._on_event)

    # ------------------------------------------------------------------ GUI
    def _build_gui(self) -> None:
        gui, ex = self.client.gui, self.explorer
        self.md_status = gui.add_markdown("**NWM Explorer** — loading…")
        tabs = gui.add_tab_group()
        with tabs.add_tab("Draw"):
            self.dd_click = gui.add_dropdown("Click adds", ["waypoint", "start", "goal", "forbidden zone",
                                                            "forbidden circle"],
                                             initial_value="waypoint")
            self.btn_undo = gui.add_button("Undo waypoint")
            self.num_del = gui.add_number("Waypoint #", 0, min=0, max=255, step=1)
            self.btn_del = gui.add_button("Delete waypoint #")
            self.btn_clear = gui.add_button("Clear path")
            self.sl_speed = gui.add_slider("Speed (x 0.25 m/frame)", 0.2, 3.0, 0.1, 1.0)
            self.md_path = gui.add_markdown("Click on the ground to add waypoints.")
        with tabs.add_tab("Model"):
            self.dd_sampler = gui.add_dropdown("Sampler", SAMPLERS, initial_value=ex.settings.default_sampler)
            self.sl_steps = gui.add_slider("Denoising steps", 2, 250, 1, ex.settings.default_sampler_steps)
            self.dd_spacing = gui.add_dropdown("Timestep spacing", SPACING_CHOICES, initial_value=MODEL_DEFAULT)
            self.dd_skip = gui.add_dropdown("Time skip", ["1", "2", "4"], initial_value="1")
            self.dd_block = gui.add_dropdown("Predictions per hop", BLOCKS, initial_value="1")
            self.sl_samples = gui.add_slider("Samples", 1, min(16, ex.settings.max_samples), 1, 1)
            self.num_seed = gui.add_number("Seed (-1 = fresh)", -1, min=-1, max=2**31 - 1, step=1)
            self.md_cost = gui.add_markdown("")
            self.btn_rollout = gui.add_button("Roll out", color="blue")
            self.progress = gui.add_progress_bar(0.0, visible=False)
            self.sl_frame = gui.add_slider("Timeline", 0, 1, 1, 0, disabled=True)
            self.img_view = gui.add_image(np.zeros((64, 192, 3), np.uint8), label="imagined | truth | difference")
            self.img_curve = gui.add_image(np.full((120, 300, 3), 255, np.uint8), label="hallucination meter")
            self.md_metrics = gui.add_markdown("")
        with tabs.add_tab("World"):
            self.dd_family = gui.add_dropdown("Family", FAMILIES, initial_value=FAMILIES[0])
            self.num_mapseed = gui.add_number("Map seed", 0, min=0, max=1_999_999, step=1)
            self.btn_map = gui.add_button("Load map")
            self.btn_start = gui.add_button("Random start")
            self.sl_wall = gui.add_slider("Wall height (view)", 0.2, 2.0, 0.1, 1.0)
            self.md_world = gui.add_markdown("")
        with tabs.add_tab("Dataset"):
            names = ex.engine.datasets.names()
            self.dd_dataset = gui.add_dropdown("Dataset", names or ["(none configured)"],
                                               initial_value=(names or ["(none configured)"])[0])
            self.dd_traj = gui.add_dropdown("Trajectory", ["-"], initial_value="-")
            self.num_t = gui.add_number("Start frame t", 3, min=0, max=1_000_000, step=1)
            self.btn_dstart = gui.add_button("Start from this frame")
            self.sl_replay = gui.add_slider("Replay steps", 1, 32, 1, 8)
            self.btn_replay = gui.add_button("Replay recorded trajectory")
            self.btn_dclear = gui.add_button("Back to a map start")
            self.md_dataset = gui.add_markdown("Datasets are configured in the server settings (`datasets:`)."
                                               if not names else "Pick a trajectory and a frame.")
        with tabs.add_tab("Drive"):
            self.sl_dx = gui.add_slider("dx (m/step)", -0.5, 1.0, 0.05, 0.25)
            self.sl_dy = gui.add_slider("dy (m/step)", -0.5, 0.5, 0.05, 0.0)
            self.sl_dyaw = gui.add_slider("dyaw (deg/step)", -45, 45, 1, 15)
            self.sl_k = gui.add_slider("Time shift (frames)", 1, 8, 1, 1)
            self.btn_fwd = gui.add_button("Forward (dx)")
            self.btn_left = gui.add_button("Turn left (dyaw)")
            self.btn_right = gui.add_button("Turn right (-dyaw)")
            self.btn_step = gui.add_button("Step (dx, dy, dyaw)")
            self.btn_dreset = gui.add_button("Reset drive at start")
            self.img_drive = gui.add_image(np.zeros((64, 128, 3), np.uint8), label="imagined | truth")
            self.md_drive = gui.add_markdown("")
        with tabs.add_tab("Plan"):
            self.sl_n = gui.add_slider("Policy samples", 4, 64, 1, 16)
            self.dd_preset = gui.add_dropdown("Constraint", ["none"], initial_value="none")
            self.btn_rank = gui.add_button("Rank samples toward goal")
            self.btn_plan = gui.add_button("Plan (CEM)")
            self.btn_zclear = gui.add_button("Clear forbidden zones")
            self.num_cand = gui.add_number("Show candidate #", 0, min=0, max=255, step=1)
            self.btn_cand = gui.add_button("Roll out candidate #")
            self.img_energy = gui.add_image(np.full((120, 300, 3), 255, np.uint8), label="energies")
            self.md_plan = gui.add_markdown("Set a goal (Click adds: goal), then rank or plan.")
        with tabs.add_tab("A/B"):
            models = ["(hosted)"] + sorted(ex.known_models())
            self.dd_ab_model_a = gui.add_dropdown("A: model", models, initial_value="(hosted)")
            self.sl_ab_steps_a = gui.add_slider("A: denoising steps", 2, 250, 1, ex.settings.default_sampler_steps)
            self.dd_ab_model_b = gui.add_dropdown("B: model", models, initial_value="(hosted)")
            self.dd_ab_sampler_b = gui.add_dropdown("B: sampler", SAMPLERS, initial_value="ddpm")
            self.sl_ab_steps_b = gui.add_slider("B: denoising steps", 2, 250, 1, 250)
            self.btn_ab = gui.add_button("Compare A/B on the drawn path")
            self.sl_ab_frame = gui.add_slider("A/B frame", 0, 1, 1, 0, disabled=True)
            self.img_ab = gui.add_image(np.zeros((64, 192, 3), np.uint8), label="A | B | truth")
            self.img_ab_curve = gui.add_image(np.full((120, 300, 3), 255, np.uint8), label="PSNR to truth: A, B")
            self.md_ab = gui.add_markdown("Draw a path, pick two models or sampler settings (one seed), compare.")
        with tabs.add_tab("Export"):
            self.btn_gif = gui.add_button("Download GIF")
            self.btn_mp4 = gui.add_button("Download mp4")
            self.btn_save = gui.add_button("Save session")
            self.md_export = gui.add_markdown("")
        self._wire()

    def _guard(self, fn):
        def wrapped(event):
            if self.syncing:
                return
            try:
                fn(event)
            except Exception as e:  # noqa: BLE001 - show, never crash the scene
                self.notify("Cannot do that", str(e), error=True)
        return wrapped

    def notify(self, title: str, body: str, error: bool = False) -> None:
        try:
            self.client.add_notification(title, body, auto_close_seconds=6.0, color="red" if error else None)
        except Exception:  # noqa: BLE001
            log.debug("notification failed", exc_info=True)

    def _wire(self) -> None:
        ex = self.explorer
        g = self._guard
        self.dd_click.on_update(g(lambda e: setattr(self, "click_mode", self.dd_click.value)))
        self.btn_undo.on_click(g(lambda e: ex.delete_waypoint(self.ws)))
        self.btn_del.on_click(g(lambda e: ex.delete_waypoint(self.ws, int(self.num_del.value))))
        self.btn_clear.on_click(g(lambda e: ex.set_waypoints(self.ws, [])))

        def speed(e):
            self.ws.speed = float(self.sl_speed.value)
            self.ws.emit("waypoints", reason="speed", count=len(self.ws.waypoints))
        self.sl_speed.on_update(g(speed))

        def settings(e):
            seed = int(self.num_seed.value)
            ex.update_settings(self.ws, sampler=self.dd_sampler.value, steps=int(self.sl_steps.value),
                               timestep_spacing=spacing_setting(self.dd_spacing.value),
                               time_skip=int(self.dd_skip.value), block=int(self.dd_block.value),
                               samples=int(self.sl_samples.value),
                               seed=None if seed < 0 else seed)
        for h in (self.dd_sampler, self.sl_steps, self.dd_spacing, self.dd_skip, self.dd_block, self.sl_samples,
                  self.num_seed):
            h.on_update(g(settings))
        self.btn_rollout.on_click(g(lambda e: ex.workspace_rollout(self.ws)))
        self.sl_frame.on_update(g(lambda e: ex.set_frame(self.ws, int(self.sl_frame.value))))
        self.btn_map.on_click(g(lambda e: ex.set_world(self.ws, self.dd_family.value, int(self.num_mapseed.value))))
        self.btn_start.on_click(g(lambda e: ex.random_start(self.ws)))

        def dataset_changed(e=None):
            name = self.dd_dataset.value
            if name not in ex.engine.datasets.names():
                return
            rows = ex.dataset_call(ex.engine.datasets.trajectories, name, None, 0, 200, ex.engine.image_size)
            opts = [r["name"] for r in rows["trajectories"]] or ["-"]
            self.syncing = True
            try:
                self.dd_traj.options = opts
                self.dd_traj.value = opts[0]
            finally:
                self.syncing = False
        self.dd_dataset.on_update(g(dataset_changed))
        try:
            dataset_changed()
        except Exception:  # noqa: BLE001 - a broken dataset is reported when it is used
            log.debug("dataset listing failed", exc_info=True)
        self.btn_dstart.on_click(g(lambda e: ex.set_dataset_start(self.ws, self.dd_dataset.value, self.dd_traj.value,
                                                                  int(self.num_t.value))))
        self.btn_replay.on_click(g(lambda e: ex.workspace_replay(self.ws, int(self.sl_replay.value))))
        self.btn_dclear.on_click(g(lambda e: ex.clear_dataset(self.ws)))
        self.sl_wall.on_update(g(lambda e: self.draw_map()))

        def drive(dx, dy, dyaw):
            k = int(self.sl_k.value)
            ex.drive_step(self.ws, dx, dy, dyaw, k)
        self.btn_fwd.on_click(g(lambda e: drive(float(self.sl_dx.value), 0.0, 0.0)))
        self.btn_left.on_click(g(lambda e: drive(0.0, 0.0, abs(float(self.sl_dyaw.value)))))
        self.btn_right.on_click(g(lambda e: drive(0.0, 0.0, -abs(float(self.sl_dyaw.value)))))
        self.btn_step.on_click(g(lambda e: drive(float(self.sl_dx.value), float(self.sl_dy.value),
                                                float(self.sl_dyaw.value))))
        self.btn_dreset.on_click(g(lambda e: ex.drive_reset(self.ws)))

        def planning(kind):
            def run(e):
                if ex.planner is None:
                    raise RuntimeError("Planning is not available in this build yet (nwm.planning is missing).")
                preset = None if self.dd_preset.value == "none" else self.dd_preset.value
                self.ws.preset = preset
                ex.planner.workspace_run(self.ws, kind, n=int(self.sl_n.value))
            return run
        self.btn_rank.on_click(g(planning("rank")))
        self.btn_plan.on_click(g(planning("plan")))

        def zclear(e):
            self.ws.forbidden, self.ws.circles = [], []
            self.ws.emit("forbidden", zones=[], circles=[])
        self.btn_zclear.on_click(g(zclear))

        def cand(e):
            if ex.planner is None:
                raise RuntimeError("Planning is not available in this build yet.")
            ex.planner.rollout_candidate(self.ws, int(self.num_cand.value))
        self.btn_cand.on_click(g(cand))

        def ab(e):
            s = self.ws.settings
            arm = lambda model, sampler, steps: {"model": None if model == "(hosted)" else model,
                                                 "settings": {"sampler": sampler, "steps": int(steps),
                                                              "timestep_spacing": s.get("timestep_spacing"),
                                                              "time_skip": int(s.get("time_skip", 1)),
                                                              "block": int(s.get("block", 1))}}
            ex.workspace_ab(self.ws, arm(self.dd_ab_model_a.value, self.dd_sampler.value, self.sl_ab_steps_a.value),
                            arm(self.dd_ab_model_b.value, self.dd_ab_sampler_b.value, self.sl_ab_steps_b.value))
            self.md_ab.content = "A/B queued…"
        self.btn_ab.on_click(g(ab))
        self.sl_ab_frame.on_update(g(lambda e: self.show_ab_frame()))

        def export(fmt):
            def run(e):
                if not self.ws.rollout_id:
                    raise RuntimeError("Roll out a path first.")
                result = ex.engine.results.get(self.ws.rollout_id)
                from server.export import export_rollout
                path = export_rollout(result, fmt, ex.exports_dir)
                self.client.send_file_download(path.name, path.read_bytes())
                self.md_export.content = f"Exported `{path.name}` ({path.stat().st_size // 1024} KiB)."
            return run
        self.btn_gif.on_click(g(export("gif")))
        self.btn_mp4.on_click(g(export("mp4")))

        def save(e):
            if not self.ws.rollout_id:
                raise RuntimeError("Roll out a path first.")
            doc = ex.session_of(self.ws.rollout_id, "viser session", self.ws.frame, self.ws)
            sid = ex.sessions.save(doc)
            self.ws.emit("session_saved", session_id=sid)
            self.md_export.content = f"Saved session `{sid}`. Open it at `/?session={sid}&frame={self.ws.frame}`."
        self.btn_save.on_click(g(save))

    # ------------------------------------------------------------------ events
    def _on_event(self, ws, kind: str, data: dict) -> None:
        if ws is not self.ws:
            return
        with self.lock:
            if kind == "world":
                self.redraw_all()
            elif kind == "start":
                self.draw_start()
                self.draw_path()
            elif kind == "waypoints":
                if data.get("reason") != "move" or self.n_waypoint_handles != len(ws.waypoints):
                    self.draw_waypoints()
                self.draw_path()
            elif kind == "settings":
                self.sync_gui()
                self.draw_path()
            elif kind == "rollout_started":
                self.clear_rollout()
                self.progress.visible = True
                self.progress.value = 0.0
                self.md_status.content = f"Rolling out {data.get('n')} predictions (seed {data.get('seed')})…"
            elif kind == "rollout_frame":
                self.progress.value = min(100.0, 100.0 * (data["step"] + 1) / max(int(data["n"]), 1))
            elif kind == "rollout_done":
                self.progress.visible = False
                self.draw_rollout()
            elif kind == "rollout_failed":
                self.progress.visible = False
                self.md_status.content = f"Rollout {data.get('status')}: {data.get('error')}"
            elif kind == "frame":
                self.show_frame()
            elif kind == "drive":
                self.draw_drive()
            elif kind == "forbidden":
                self.draw_forbidden()
                self.draw_path()
            elif kind == "goal":
                self.draw_goal()
            elif kind in ("rank_done", "plan_progress", "plan_done"):
                self.draw_planning(kind, data)
            elif kind == "ab_done":
                self.ab_id = data["ab_id"]
                self.draw_ab()
            elif kind == "ab_failed":
                self.md_ab.content = f"A/B {data.get('status')}: {data.get('error')}"

    # ------------------------------------------------------------------ drawing
    def redraw_all(self) -> None:
        self.sync_gui()
        self.draw_map()
        self.draw_dataset()
        self.draw_start()
        self.draw_waypoints()
        self.draw_path()
        self.draw_forbidden()
        self.draw_goal()
        self.clear_rollout()
        if self.ws.rollout_id and self.explorer.engine.results.get(self.ws.rollout_id) is not None:
            self.draw_rollout()
        card = self.explorer.engine.card
        warn = f" — ⚠ {card['warning']}" if card.get("warning") else ""
        self.md_status.content = f"**Model** `{card.get('name', '…')}`{warn}  \nworkspace `{self.ws.id}`"

    def sync_gui(self) -> None:
        ws = self.ws
        self.syncing = True
        try:
            s = ws.settings
            self.dd_sampler.value = s.get("sampler", DEFAULT_SAMPLER_KIND)
            self.sl_steps.value = int(min(max(s.get("steps", DEFAULT_SAMPLER_STEPS), 2), 250))
            self.dd_spacing.value = s.get("timestep_spacing") or MODEL_DEFAULT
            select_value(self.dd_skip, s.get("time_skip", 1))
            select_value(self.dd_block, s.get("block", 1))
            self.sl_samples.value = int(min(s.get("samples", 1), self.sl_samples.max))
            self.num_seed.value = -1 if s.get("seed") is None else int(s["seed"])
            self.dd_family.value = ws.family
            self.num_mapseed.value = int(ws.seed)
            self.sl_speed.value = float(ws.speed)
            if self.explorer.planner is not None:
                opts = ["none"] + list(self.explorer.planner.presets())
                if tuple(self.dd_preset.options) != tuple(opts):
                    self.dd_preset.options = opts
        finally:
            self.syncing = False
        self.update_cost()

    def update_cost(self) -> None:
        ws, ex = self.ws, self.explorer
        n, cost = ex.path_cost(ws)
        block = int(ws.settings.get("block", 1))
        self.md_cost.content = (f"Cost ≈ **{cost:.1f} s**: {n} predictions"
                                f"{f' in hops of {block}' if block > 1 else ''} × "
                                f"{ws.settings.get('steps')} denoising steps × {ws.settings.get('samples')} samples "
                                f"({ex.engine.forward_ms:.0f} ms per forward at batch 1).")

    def draw_map(self) -> None:
        from server.engine import get_map
        sc, ws = self.client.scene, self.ws
        if ws.dataset and ws.source.get("dataset") and self.explorer.engine.datasets.world_of(ws.dataset) is None:
            self.draw_mapless()
            return
        m = get_map(ws.family, ws.seed)
        xmin, ymin, xmax, ymax = m.bounds
        cx, cy = (xmin + xmax) / 2, (ymin + ymax) / 2
        sc.add_box("/map/floor", color=tuple(int(c) for c in m.floor_rgb),
                   dimensions=(xmax - xmin, ymax - ymin, 0.02), position=(cx, cy, -0.011))
        mesh = self.scene.map_mesh(ws.family, ws.seed, float(self.sl_wall.value))
        sc.add_mesh_trimesh("/map/walls", mesh)
        sc.add_grid("/map/grid", width=xmax - xmin, height=ymax - ymin, cell_size=1.0, section_size=5.0,
                    position=(cx, cy, 0.001))
        size = max(xmax - xmin, ymax - ymin)
        try:
            self.client.camera.position = (cx, cy - 0.35 * size, 1.1 * size)
            self.client.camera.look_at = (cx, cy, 0.0)
        except Exception:  # noqa: BLE001 - camera may not be ready on a fresh client
            pass
        self.md_world.content = (f"Map `{m.name}` ({'held-out' if ws.seed >= 1_000_000 else 'train'} seed), "
                                 f"{xmax - xmin:.0f} × {ymax - ymin:.0f} m")

    def draw_mapless(self) -> None:
        """A dataset without a map: a grid around its recorded trajectory, no walls."""
        sc, ws, ex = self.client.scene, self.ws, self.explorer
        sc.remove_by_name("/map")
        poses = np.asarray(ex.dataset_call(ex.engine.datasets.trajectory, ws.dataset["name"], ws.dataset["traj"],
                                           ex.engine.image_size)["poses"])
        lo, hi = poses[:, :2].min(0) - 2.0, poses[:, :2].max(0) + 2.0
        c, size = (lo + hi) / 2, hi - lo
        sc.add_grid("/map/grid", width=float(size[0]), height=float(size[1]), cell_size=1.0, section_size=5.0,
                    position=(float(c[0]), float(c[1]), 0.0))
        try:
            self.client.camera.position = (float(c[0]), float(c[1] - 0.35 * size.max()), float(1.1 * size.max()))
            self.client.camera.look_at = (float(c[0]), float(c[1]), 0.0)
        except Exception:  # noqa: BLE001
            pass
        self.md_world.content = (f"Dataset `{ws.dataset['name']}` has no map: the truth is the nearest recorded "
                                 "frame (by pose).")

    def draw_dataset(self) -> None:
        """The recorded trajectory of a dataset start (grey), and its start frame on a frustum."""
        sc, ws, ex = self.client.scene, self.ws, self.explorer
        sc.remove_by_name("/dataset")
        ref = ws.dataset
        if not ref:
            return
        dh = ex.engine.datasets
        info = ex.dataset_call(dh.trajectory, ref["name"], ref["traj"], ex.engine.image_size)
        poses = np.asarray(info["poses"])
        pts = np.concatenate([poses[:, :2], np.full((len(poses), 1), 0.03)], 1).astype(np.float32)
        sc.add_point_cloud("/dataset/recorded", pts, colors=(120, 120, 140), point_size=0.05)
        t = int(ref["t"])
        img = ex.dataset_call(dh.frames, ref, [t], ex.engine.image_size)[0]
        p = poses[t]
        sc.add_camera_frustum("/dataset/frame", fov=math.radians(90), aspect=1.0, scale=0.35, color=(120, 60, 160),
                              image=img, format="png", position=(p[0], p[1], EYE + 0.4), wxyz=yaw_wxyz(float(p[2])))
        truth = "the oracle's render of its map" if info["map"] else "the nearest recorded frame"
        self.md_dataset.content = (f"Start: `{ref['name']}` / `{ref['traj']}` frame **{t}** of {info['length']} "
                                   f"({info['split']}). Context = recorded frames {max(t - 3, 0)}..{t}; truth = "
                                   f"{truth}.")

    def draw_start(self) -> None:
        sc, s = self.client.scene, self.ws.start
        sc.add_frame("/start", axes_length=0.5, axes_radius=0.03, position=(s[0], s[1], 0.05), wxyz=z_wxyz(s[2]))
        sc.add_label("/start/label", "start", position=(0, 0, 0.6))
        self.start_frustum = sc.add_camera_frustum("/start_cam", fov=math.radians(90), aspect=1.0, scale=0.25,
                                                   color=(20, 20, 20), position=(s[0], s[1], EYE),
                                                   wxyz=yaw_wxyz(s[2]))

    def draw_waypoints(self) -> None:
        sc, ws, ex = self.client.scene, self.ws, self.explorer
        sc.remove_by_name("/waypoints")
        self.n_waypoint_handles = len(ws.waypoints)
        for i, (x, y) in enumerate(ws.waypoints):
            ctrl = sc.add_transform_controls(f"/waypoints/{i}", scale=0.45, active_axes=(True, True, False),
                                             disable_rotations=True, disable_sliders=False,
                                             position=(x, y, 0.05), depth_test=False)
            sc.add_icosphere(f"/waypoints/{i}/ball", radius=0.09, color=(240, 200, 40))
            sc.add_label(f"/waypoints/{i}/label", str(i), position=(0, 0, 0.25))

            def moved(event, i=i, ctrl=ctrl):
                if self.syncing:
                    return
                p = ctrl.position
                try:
                    ex.move_waypoint(ws, i, (float(p[0]), float(p[1])))
                except Exception:  # noqa: BLE001
                    pass
            ctrl.on_update(moved)

    def draw_path(self) -> None:
        sc, ws = self.client.scene, self.ws
        pts = [list(ws.start[:2])] + [list(w) for w in ws.waypoints]
        if len(pts) >= 2:
            sc.add_spline_catmull_rom("/path/line", np.array([[x, y, 0.04] for x, y in pts]), tension=0.0,
                                      curve_type="catmullrom", thickness=0.04, color=(240, 200, 40))
        else:
            sc.remove_by_name("/path/line")
        preview = self.explorer.path_preview(ws)
        poses = np.asarray(preview["poses"]).reshape(-1, 3)
        if len(poses):
            pp = np.concatenate([poses[:, :2], np.full((len(poses), 1), 0.06)], 1)
            sc.add_point_cloud("/path/steps", pp.astype(np.float32), colors=(30, 30, 30), point_size=0.07)
        else:
            sc.remove_by_name("/path/steps")
        bad = preview.get("violations") or []
        if bad and len(poses):
            vp = np.concatenate([poses[bad, :2], np.full((len(bad), 1), 0.09)], 1)
            sc.add_point_cloud("/path/violations", vp.astype(np.float32), colors=(255, 0, 0), point_size=0.14)
        else:
            sc.remove_by_name("/path/violations")
        n = len(poses)
        acts = preview["actions"][:6]
        rows = "  \n".join(f"{i}: dx {s[0]:+.2f} dy {s[1]:+.2f} m, dyaw {math.degrees(s[2]):+.0f}° → a = "
                           f"({a[0]:+.2f}, {a[1]:+.2f}, {a[2]:+.2f})"
                           for i, (s, a) in enumerate(zip(preview["steps"][:6], acts)))
        self.md_path.content = (f"{len(ws.waypoints)} waypoints → **{n} frames** at "
                                f"{self.explorer.engine.spacing * ws.speed:.2f} m/frame.  \n{rows}"
                                + ("  \n…" if n > 6 else "")
                                + (f"  \n⚠ {len(bad)} frames inside a forbidden zone (red)" if bad else ""))
        self.update_cost()

    def clear_rollout(self) -> None:
        sc = self.client.scene
        sc.remove_by_name("/rollout")
        self.frustums, self.truth_frustums, self.drawn_rollout = {}, {}, None
        self.sl_frame.disabled = True

    def draw_rollout(self) -> None:
        ex, ws, sc = self.explorer, self.ws, self.client.scene
        result = ex.engine.results.get(ws.rollout_id) if ws.rollout_id else None
        if result is None:
            return
        self.clear_rollout()
        with self.client.atomic():
            for i, pose in enumerate(result.poses):
                wxyz = yaw_wxyz(float(pose[2]))
                self.frustums[i] = sc.add_camera_frustum(
                    f"/rollout/pred/{i}", fov=math.radians(90), aspect=1.0, scale=0.3, color=(40, 90, 220),
                    image=result.pred[0, i], format="png", position=(pose[0], pose[1], EYE), wxyz=wxyz)
                self.clickable(self.frustums[i], lambda i=i: ex.set_frame(ws, i))
                if result.truth is not None:
                    self.truth_frustums[i] = sc.add_camera_frustum(
                        f"/rollout/truth/{i}", fov=math.radians(90), aspect=1.0, scale=0.3, color=(30, 160, 60),
                        image=result.truth[i], format="png", position=(pose[0], pose[1], EYE + 0.75), wxyz=wxyz)
            sc.add_label("/rollout/label_pred", "imagined", position=(*result.poses[0][:2], EYE - 0.25))
            if result.truth is not None:
                sc.add_label("/rollout/label_truth", "truth", position=(*result.poses[0][:2], EYE + 1.1))
        self.drawn_rollout = result.id
        self.syncing = True
        try:
            self.sl_frame.max = max(result.n_pred - 1, 1)
            self.sl_frame.value = min(ws.frame, result.n_pred - 1)
            self.sl_frame.disabled = False
        finally:
            self.syncing = False
        if result.psnr:
            self.img_curve.image = plot_curve({
                "psnr": (result.psnr, (220, 60, 40), 5.0, 35.0),
                "ssim": ([s * 30 + 5 for s in result.ssim], (40, 90, 220), 5.0, 35.0)},
                title="PSNR (red, 5-35 dB), SSIM (blue, 0-1) per step")
        t = result.timing
        self.md_status.content = (f"Rollout `{result.id}` seed **{result.spec.seed}**: {result.n_pred} predictions in "
                                  f"{t.get('request_to_last_frame_ms', t.get('compute_ms', 0)):.0f} ms"
                                  + (f"  \n⚠ {result.warning}" if result.warning else ""))
        self.show_frame()

    def show_frame(self) -> None:
        ex, ws = self.explorer, self.ws
        result = ex.engine.results.get(ws.rollout_id) if ws.rollout_id else None
        if result is None:
            return
        i = min(ws.frame, result.n_pred - 1)
        for j, f in self.frustums.items():
            f.color = (250, 200, 0) if j == i else (40, 90, 220)
            f.scale = 0.45 if j == i else 0.3
        tiles = [result.pred[0, i]]
        if result.truth is not None:
            tiles += [result.truth[i], result.image("diff", i)]
        big = cv2.resize(np.concatenate(tiles, 1), None, fx=3, fy=3, interpolation=cv2.INTER_NEAREST)
        self.img_view.image = big
        self.syncing = True
        try:
            self.sl_frame.value = i
        finally:
            self.syncing = False
        d = result.pred_steps[i]
        a = paths.model_actions(d, ex.engine.spacing)
        m = f"PSNR {result.psnr[i]:.1f} dB, SSIM {result.ssim[i]:.3f}" if result.psnr else "no truth (unknown environment)"
        spread = f", spread {result.spread[i]:.1f}" if result.spread else ""
        self.md_metrics.content = (f"**Step {i + 1}/{result.n_pred}** — action dx {d[0]:+.2f} m, dy {d[1]:+.2f} m, "
                                   f"dyaw {math.degrees(d[2]):+.0f}°  (model: {a[0]:+.2f}, {a[1]:+.2f}, {a[2]:+.2f})"
                                   f"  \n{m}{spread}")

    def _ab_rollouts(self):
        ex = self.explorer
        res = ex.ab_results.get(getattr(self, "ab_id", None) or "")
        if res is None:
            return None, None, None
        return res, ex.engine.results.get(res["a"]["rollout_id"]), ex.engine.results.get(res["b"]["rollout_id"])

    def draw_ab(self) -> None:
        res, ra, rb = self._ab_rollouts()
        if ra is None or rb is None:
            return
        n = min(ra.n_pred, rb.n_pred)
        self.syncing = True
        try:
            self.sl_ab_frame.max = max(n - 1, 1)
            self.sl_ab_frame.value = 0
            self.sl_ab_frame.disabled = n < 2
        finally:
            self.syncing = False
        curves = res["curves"]
        if curves["psnr_a"] and curves["psnr_b"]:
            self.img_ab_curve.image = plot_curve({"A": (curves["psnr_a"], (220, 60, 40), 5.0, 35.0),
                                                  "B": (curves["psnr_b"], (40, 90, 220), 5.0, 35.0)},
                                                 title="PSNR to truth per step: A red, B blue (5-35 dB)")
        sm = res["summary"]
        fmt = lambda v: "-" if v is None else f"{v:.2f}"
        self.md_ab.content = (f"**A** {res['a']['label']}  \n**B** {res['b']['label']}  \n"
                              f"mean PSNR to truth A {fmt(sm.get('mean_psnr_a'))} / B {fmt(sm.get('mean_psnr_b'))} dB; "
                              f"A vs B {fmt(sm.get('mean_psnr_a_vs_b'))} dB")
        self.show_ab_frame()

    def show_ab_frame(self) -> None:
        res, ra, rb = self._ab_rollouts()
        if ra is None or rb is None:
            return
        i = min(int(self.sl_ab_frame.value), ra.n_pred - 1, rb.n_pred - 1)
        tiles = [ra.pred[0, i], rb.pred[0, i]] + ([ra.truth[i]] if ra.truth is not None else [])
        if tiles[0].shape == tiles[1].shape:
            self.img_ab.image = cv2.resize(np.concatenate(tiles, 1), None, fx=3, fy=3, interpolation=cv2.INTER_NEAREST)

    def draw_drive(self) -> None:
        ws, sc = self.ws, self.client.scene
        st = ws.drive
        if st is None:
            return
        pose = st["pose"]
        last = st.get("last")
        img = last["frame"] if last else st["context"][-1]
        sc.add_camera_frustum("/drive/cam", fov=math.radians(90), aspect=1.0, scale=0.4, color=(240, 120, 20),
                              image=img, format="png", position=(pose[0], pose[1], EYE), wxyz=yaw_wxyz(float(pose[2])))
        if last:
            tiles = [last["frame"]] + ([last["truth"]] if last["truth"] is not None else [])
            self.img_drive.image = cv2.resize(np.concatenate(tiles, 1), None, fx=3, fy=3,
                                              interpolation=cv2.INTER_NEAREST)
            a, m = last["action"], last["metric"]
            met = last.get("metrics") or {}
            self.md_drive.content = (f"t = {last['t']}: action (dx {m[0]:+.2f} m, dy {m[1]:+.2f} m, dyaw "
                                     f"{math.degrees(m[2]):+.0f}°) → model ({a[0]:+.2f}, {a[1]:+.2f}, {a[2]:+.2f})  \n"
                                     f"latency **{last.get('latency_ms', last['compute_ms']):.0f} ms**"
                                     + (f", PSNR {met['psnr']:.1f} dB" if met else ""))

    def draw_forbidden(self) -> None:
        sc = self.client.scene
        sc.remove_by_name("/zones")
        for i, (x0, y0, x1, y1) in enumerate(self.ws.forbidden):
            sc.add_box(f"/zones/{i}", color=(230, 30, 30), dimensions=(x1 - x0, y1 - y0, 0.05), opacity=0.45,
                       position=((x0 + x1) / 2, (y0 + y1) / 2, 0.03))
        for i, (cx, cy, r) in enumerate(self.ws.circles):
            sc.add_cylinder(f"/zones/c{i}", radius=float(r), height=0.05, color=(230, 30, 30), opacity=0.45,
                            position=(float(cx), float(cy), 0.03))

    def draw_goal(self) -> None:
        sc, g = self.client.scene, self.ws.goal
        if g is None:
            sc.remove_by_name("/goal")
            return
        sc.add_camera_frustum("/goal", fov=math.radians(90), aspect=1.0, scale=0.35, color=(200, 30, 200),
                              position=(g[0], g[1], EYE), wxyz=yaw_wxyz(float(g[2])))
        sc.add_label("/goal/label", "goal", position=(0, -0.3, 0))

    def draw_planning(self, kind: str, data: dict) -> None:
        planner = self.explorer.planner
        if planner is not None:
            planner.draw(self, kind, data)

    # ------------------------------------------------------------------ clicks
    def clickable(self, handle, action) -> None:
        """Make a scene node clickable; the same click is then not also taken as a ground click."""
        def cb(event):
            self.last_node_click = (time.time(), tuple(np.round(event.screen_pos, 4)) if event.screen_pos else None)
            try:
                action()
            except Exception as e:  # noqa: BLE001
                self.notify("Cannot do that", str(e), error=True)
        try:
            handle.on_click(cb)
        except Exception:  # noqa: BLE001 - not every node kind is clickable
            pass

    def was_node_click(self, screen_pos) -> bool:
        t, pos = getattr(self, "last_node_click", (0.0, None))
        return time.time() - t < 1.0 and pos is not None and screen_pos is not None and \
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
            ws.goal = np.array([x, y, math.atan2(last[1], last[0])])
            ws.emit("goal", goal=ws.goal.tolist())
        elif mode in ("forbidden zone", "forbidden circle"):  # two clicks: a corner and its opposite / centre and edge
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
                    ex.add_forbidden(ws, rect=rect)
                else:
                    ex.add_forbidden(ws, circle=[x0, y0, radius])
            except RequestError as e:
                self.notify(mode.capitalize(), str(e), error=True)


class ExplorerScene:
    def __init__(self, explorer):
        import viser
        self.explorer = explorer
        self.server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
        self.server.gui.configure_theme(show_share_button=False,
                                        control_width="medium", dark_mode=False)
        self.views: dict[int, ClientView] = {}
        self.pending_links: dict[int, str] = {}
        self._lock = threading.Lock()
        self._meshes: dict = {}
        self.server.on_client_connect(self._connect)
        self.server.on_client_disconnect(self._disconnect)
        self.server.scene.on_click()(self._click)
        self.server.scene.add_label("/hello", "NWM Explorer", position=(0, 0, 3), visible=False)

    @property
    def port(self) -> int:
        return self.server.get_port()

    def stop(self) -> None:
        self.server.stop()

    def map_mesh(self, family: str, seed: int, wall_height: float):
        key = (family, seed, round(wall_height, 2))
        with self._lock:
            if key not in self._meshes:
                from server.engine import get_map
                self._meshes[key] = map_mesh(get_map(family, seed), wall_height)
                while len(self._meshes) > 16:
                    self._meshes.pop(next(iter(self._meshes)))
            return self._meshes[key]

    # ------------------------------------------------------------------ clients
    def upstream_client_id(self, local_port: int) -> int | None:
        """The viser client id of the upstream socket whose local port is ``local_port`` (proxy)."""
        conns = getattr(self.server._websock_server, "_live_connections", {})
        for cid, conn in list(conns.items()):
            try:
                if conn.remote_address[1] == local_port:
                    return int(cid)
            except Exception:  # noqa: BLE001
                continue
        return None

    def link(self, client_id: int, ws_id: str) -> None:
        """Attach viser client ``client_id`` to workspace ``ws_id`` (called by the proxy)."""
        ws = self.explorer.workspaces.get(ws_id)
        with self._lock:
            view = self.views.get(client_id)
            if view is None:
                self.pending_links[client_id] = ws_id
                return
        if view.ws is not ws:
            view.attach(ws)

    def _connect(self, client) -> None:
        with self._lock:
            ws_id = self.pending_links.pop(client.client_id, None)
        ws = self.explorer.workspaces.get(ws_id or f"viser-{client.client_id}")
        view = ClientView(self, client, ws)
        with self._lock:
            self.views[client.client_id] = view
            late = self.pending_links.pop(client.client_id, None)
        if late and late != ws.id:
            view.attach(self.explorer.workspaces.get(late))

    def _disconnect(self, client) -> None:
        with self._lock:
            view = self.views.pop(client.client_id, None)
        if view is not None:
            view.detach()

    def _click(self, event) -> None:
        o, d = np.asarray(event.ray_origin, float), np.asarray(event.ray_direction, float)
        if abs(d[2]) < 1e-9:
            return
        t = -o[2] / d[2]
        if t <= 0:
            return
        x, y = (o + t * d)[:2]
        view = self.views.get(event.client_id)
        if view is None:
            return
        time.sleep(0.08)   # a click on a clickable node (frustum, candidate) is handled there, not here
        sp = event.screen_pos[0] if event.screen_pos and isinstance(event.screen_pos[0], (tuple, list)) else event.screen_pos
        if view.was_node_click(sp):
            return
        try:
            view.on_ground(float(x), float(y))
        except Exception as e:  # noqa: BLE001
            view.notify("Cannot do that", str(e), error=True)
