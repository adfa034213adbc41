"""The World tab: which map (family, seed), a random start, the walls' drawn height; and the map itself
(or, for a dataset without one, a grid around its recorded trajectory)."""
from __future__ import annotations

import numpy as np

from nwm.worlds.maps import FAMILIES
from server.limits import request_limits
from server.scene import draw
from server.scene.base import ViewBase
from server.schemas import DatasetSource


class WorldTab(ViewBase):
    def build_world_tab(self) -> None:
        gui, ex = self.client.gui, self.explorer
        self.dd_family = gui.add_dropdown("Family", FAMILIES, initial_value=FAMILIES[0])
        seed_min, seed_max = request_limits(ex.settings)["map_seed"].bounds   # the API's own bounds
        self.num_mapseed = gui.add_number("Map seed", 0, min=seed_min, max=seed_max, step=1)

        @gui.add_button("Load map").on_click
        @self.guarded
        def _(event) -> None:
            ex.set_world(self.ws, self.dd_family.value, int(self.num_mapseed.value))

        @gui.add_button("Random start").on_click
        @self.guarded
        def _(event) -> None:
            ex.random_start(self.ws)

        self.sl_wall = gui.add_slider("Wall height (view)", 0.2, 2.0, 0.1, 1.0)

        @self.sl_wall.on_update
        @self.guarded
        def _(event) -> None:
            self.draw_map()

        self.md_world = gui.add_markdown("")

    def sync_world(self) -> None:
        self.dd_family.value = self.ws.family
        self.num_mapseed.value = int(self.ws.seed)

    def draw_map(self) -> None:
        from server.sources import get_map
        ws = self.ws
        if isinstance(ws.source, DatasetSource) and self.explorer.engine.datasets.world_of(ws.dataset) is None:
            self.draw_mapless()
            return
        m = get_map(ws.family, ws.seed)
        draw.draw_map(self.client.scene, m, self.scene.map_mesh(ws.family, ws.seed, float(self.sl_wall.value)))
        xmin, ymin, xmax, ymax = m.bounds
        draw.look_down_at(self.client, (xmin + xmax) / 2, (ymin + ymax) / 2, max(xmax - xmin, ymax - ymin))
        self.md_world.content = (f"Map `{m.name}` ({'held-out' if ws.seed >= 1_000_000 else 'train'} seed), "
                                 f"{xmax - xmin:.0f} × {ymax - ymin:.0f} m")

    def draw_mapless(self) -> None:
        """A dataset without a map: a grid around its recorded trajectory, no walls."""
        ws, ex = self.ws, self.explorer
        poses = np.asarray(ex.engine.datasets.trajectory(ws.dataset.name, ws.dataset.traj,
                                                         ex.engine.image_size).poses)
        c, size = draw.draw_grid_around(self.client.scene, poses)
        draw.look_down_at(self.client, float(c[0]), float(c[1]), float(size.max()))
        self.md_world.content = (f"Dataset `{ws.dataset.name}` has no map: the truth is the nearest recorded "
                                 "frame (by pose).")
