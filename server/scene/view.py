"""One viser client's view: its tabs (``tab_*.py``), bound to one workspace at a time, redrawn from the
workspace's events."""
from __future__ import annotations

from server.scene.picking import Picking
from server.scene.tab_ab import ABTab
from server.scene.tab_dataset import DatasetTab
from server.scene.tab_draw import DrawTab
from server.scene.tab_drive import DriveTab
from server.scene.tab_export import ExportTab
from server.scene.tab_model import ModelTab
from server.scene.tab_plan import PlanTab
from server.scene.tab_world import WorldTab


class ClientView(DrawTab, ModelTab, WorldTab, DatasetTab, DriveTab, PlanTab, ABTab, ExportTab, Picking):
    """What one viser client sees and can do; bound to one workspace at a time."""

    def __init__(self, scene, client, ws):
        super().__init__(scene, client)
        gui = client.gui
        self.md_status = gui.add_markdown("**NWM Explorer** — loading…")
        tabs = gui.add_tab_group()
        for title, build in (("Draw", self.build_draw_tab), ("Model", self.build_model_tab),
                             ("World", self.build_world_tab), ("Dataset", self.build_dataset_tab),
                             ("Drive", self.build_drive_tab), ("Plan", self.build_plan_tab),
                             ("A/B", self.build_ab_tab), ("Export", self.build_export_tab)):
            with tabs.add_tab(title):
                build()
        self.event_handlers = {
            "world": lambda data: (self.clear_planning(), self.redraw_all()),
            "start": lambda data: (self.draw_start(), self.draw_path()),
            "waypoints": self.on_waypoints,
            "settings": lambda data: (self.sync_gui(), self.draw_path()),
            "rollout_started": self.on_rollout_started,
            "rollout_frame": self.on_rollout_frame,
            "rollout_done": self.on_rollout_done,
            "rollout_shown": self.on_rollout_shown,
            "rollout_failed": self.on_rollout_failed,
            "frame": lambda data: self.show_frame(),
            "drive": lambda data: self.draw_drive(),
            "forbidden": lambda data: (self.draw_forbidden(), self.draw_path()),
            "goal": lambda data: self.draw_goal(),
            "preset": lambda data: self.show_preset(data["preset"]),   # set by the page or another scene client
            "navigate_started": self.on_navigate_started,
            "navigate_step": self.on_navigate_step,
            **{kind: lambda data, kind=kind: self.draw_planning(kind, data)
               for kind in ("rank_done", "plan_progress", "plan_done", "candidate_selected")},
            "model": lambda data: (self.show_card(), self.sync_ab_models()),   # another model hosted: its card
            "ab_done": self.on_ab_done,
            "ab_failed": self.on_ab_failed,
        }
        self.attach(ws)

    # ------------------------------------------------------------------ binding
    def attach(self, ws) -> None:
        with self.lock:
            self.detach()
            self.ws = ws
            ws.viser_clients.add(self.client.client_id)
            ws.listeners.append(self._on_event)
            self.redraw_all()
            self.show_preset(ws.preset)   # the workspace's; a ranking's or plan's from its event (tab_plan)
            self.sync_ab_models()         # the hosted model by name (it may have loaded after this view was built)

    def detach(self) -> None:
        with self.lock:
            if self.ws is not None:
                self.ws.viser_clients.discard(self.client.client_id)
                if self._on_event in self.ws.listeners:
                    self.ws.listeners.remove(self._on_event)

    def _on_event(self, ws, kind: str, data: dict) -> None:
        if ws is not self.ws:
            return
        handler = self.event_handlers.get(kind)
        if handler is not None:
            with self.lock:
                handler(data)

    # ------------------------------------------------------------------ everything from the workspace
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
        if self.current_rollout() is not None:
            self.draw_rollout()
        card = self.explorer.engine.card
        warn = f" — ⚠ {card['warning']}" if card.get("warning") else ""
        self.md_status.content = f"**Model** `{card.get('name', '…')}`{warn}  \nworkspace `{self.ws.id}`"

    def sync_gui(self) -> None:
        with self.synced():
            self.sync_model()
            self.sync_world()
            self.sync_draw()
            self.sync_plan()
        self.update_cost()
