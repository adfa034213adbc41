"""The Dataset tab: start from a recorded frame of a configured dataset, replay a recorded trajectory;
and that trajectory drawn on the ground with its start frame."""
from __future__ import annotations

import numpy as np

from server.errors import ExplorerError
from server.explorer.edits import validated
from server.limits import request_limits
from server.scene import draw
from server.scene.base import ViewBase, log
from server.schemas import DatasetRef

NO_DATASET = "(none configured)"
NO_TRAJECTORY = "-"


class DatasetTab(ViewBase):
    def build_dataset_tab(self) -> None:
        gui, ex = self.client.gui, self.explorer
        names = ex.engine.datasets.names()
        self.dd_dataset = gui.add_dropdown("Dataset", names or [NO_DATASET], initial_value=(names or [NO_DATASET])[0])
        self.dd_traj = gui.add_dropdown("Trajectory", [NO_TRAJECTORY], initial_value=NO_TRAJECTORY)
        self.dd_dataset.on_update(self.guarded(self.list_trajectories))
        try:
            self.list_trajectories()
        except Exception:  # noqa: BLE001 - a broken dataset is reported when it is used
            log.debug("dataset listing failed", exc_info=True)
        limits = request_limits(ex.settings)   # the API's own bounds (GET /api/options)
        t_min, t_max = limits["frame_t"].bounds
        self.num_t = gui.add_number("Start frame t", 3, min=t_min, max=t_max, step=1)
        self.btn_dstart = gui.add_button("Start from this frame")

        @self.btn_dstart.on_click
        @self.guarded
        def _(event) -> None:
            ex.set_dataset_start(self.ws, self.chosen_frame())

        sl_replay = gui.add_slider("Replay steps", *limits["replay_steps"].bounds, 1, 8)

        @gui.add_button("Replay recorded trajectory").on_click
        @self.guarded
        def _(event) -> None:
            ex.workspace_replay(self.ws, int(sl_replay.value))

        @gui.add_button("Back to a map start").on_click
        @self.guarded
        def _(event) -> None:
            ex.clear_dataset(self.ws)

        self.md_dataset = gui.add_markdown("Datasets are configured in the server settings (`datasets:`)."
                                           if not names else "Pick a trajectory and a frame.")

    def chosen_frame(self) -> DatasetRef:
        """The frame the tab names; without a dataset or a trajectory, a sentence saying what to do (the
        placeholders are no names: pydantic's text about them told a person nothing)."""
        if self.dd_dataset.value == NO_DATASET:
            raise ExplorerError(422, "Choose a dataset and a trajectory first: none is configured; start the "
                                     "server with --dataset NAME=DIR (or list one under datasets: in its config).")
        if self.dd_traj.value == NO_TRAJECTORY:
            raise ExplorerError(422, f"Choose a trajectory first: dataset {self.dd_dataset.value!r} lists none.")
        return validated(DatasetRef, name=self.dd_dataset.value, traj=self.dd_traj.value, t=int(self.num_t.value))

    def list_trajectories(self, event=None) -> None:
        """Offer the chosen dataset's trajectories."""
        ex = self.explorer
        name = self.dd_dataset.value
        if name not in ex.engine.datasets.names():
            return
        rows = ex.engine.datasets.trajectories(name, None, 0, 200, ex.engine.image_size)
        opts = [r.name for r in rows.trajectories] or [NO_TRAJECTORY]
        with self.synced():
            self.dd_traj.options = opts
            self.dd_traj.value = opts[0]

    def draw_dataset(self) -> None:
        """The recorded trajectory of a dataset start (grey), and its start frame on a frustum."""
        ws, ex = self.ws, self.explorer
        self.client.scene.remove_by_name("/dataset")
        ref = ws.dataset
        if not ref:
            return
        dh = ex.engine.datasets
        info = dh.trajectory(ref.name, ref.traj, ex.engine.image_size)
        t = ref.t
        frame = dh.frames(ref, [t], ex.engine.image_size)[0]
        draw.draw_recorded(self.client.scene, np.asarray(info.poses), t, frame)
        truth = "the oracle's render of its map" if info.map else "the nearest recorded frame"
        self.md_dataset.content = (f"Start: `{ref.name}` / `{ref.traj}` frame **{t}** of {info.length} "
                                   f"({info.split}). Context = recorded frames {max(t - 3, 0)}..{t}; truth = "
                                   f"{truth} for a drawn path, the recorded frames for a replay.")
