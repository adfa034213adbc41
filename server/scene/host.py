"""The viser server: one ``ViserServer`` on 127.0.0.1 (ephemeral port), its clients' views, their link
to workspaces (made by the reverse proxy), ground clicks, and the map meshes the views share."""
from __future__ import annotations

import contextlib
import io
import logging
import threading
import time

from server.scene.draw import map_mesh
from server.scene.picking import ground_hit
from server.scene.view import ClientView

MESH_CACHE = 16  # map meshes kept (family, seed, wall height)
log = logging.getLogger("nwm.server.scene")
NODE_CLICK_WAIT_S = 0.08  # a click on a clickable node (frustum, candidate) is handled there, not on the ground


def live_connections(server) -> dict:
    """viser's open WebSocket connections by client id. viser 1.1.1 has no public API for a client's
    socket (the proxy needs its remote port to tell which client a page's tab opened), so this reads
    its private ``_websock_server._live_connections``: pin viser==1.1.1."""
    return getattr(server._websock_server, "_live_connections", {})


class ExplorerScene:
    def __init__(self, explorer):
        import viser
        self.explorer = explorer
        # viser prints its own address whatever ``verbose`` says; a newcomer opened it instead of the page, so it
        # goes to the log, and the terminal names the page alone (server.cli)
        with contextlib.redirect_stdout(io.StringIO()):
            self.server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
        log.info("viser listens on 127.0.0.1:%d (proxied under /viser/)", self.server.get_port())
        self.server.gui.configure_theme(show_share_button=False, control_width="medium", dark_mode=False)
        # No environment map and no shadows: in software WebGL (a machine without a GPU) image-based lighting and
        # shadow maps cost most of each render; without them an idle page used 0.07 cores instead of 0.16 and a
        # rollout's 16 frustums held the page's main thread (the scene's iframe shares it) for 0.3 s less (this
        # AMD EPYC; runs/ probe, docs/performance.md). The map is matte (draw.matte_glb), lit by the default lights.
        self.server.scene.configure_environment_map(hdri=None)
        self.server.scene.configure_default_lights(enabled=True, cast_shadow=False)
        self.server.scene.add_light_ambient("/ambient", intensity=1.5)   # lights the walls' vertical faces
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
                from server.sources import get_map
                self._meshes[key] = map_mesh(get_map(family, seed), wall_height)
                while len(self._meshes) > MESH_CACHE:
                    self._meshes.pop(next(iter(self._meshes)))
            return self._meshes[key]

    # ------------------------------------------------------------------ clients
    def upstream_client_id(self, local_port: int) -> int | None:
        """The viser client id of the upstream socket whose local port is ``local_port`` (proxy)."""
        for cid, conn in list(live_connections(self.server).items()):
            try:
                if conn.remote_address[1] == local_port:
                    return int(cid)
            except Exception:  # noqa: BLE001 - a closing socket has no address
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
        hit = ground_hit(event.ray_origin, event.ray_direction)
        view = self.views.get(event.client_id)
        if hit is None or view is None:
            return
        time.sleep(NODE_CLICK_WAIT_S)
        sp = event.screen_pos[0] if event.screen_pos and isinstance(event.screen_pos[0], (tuple, list)) else event.screen_pos
        if view.was_node_click(sp):
            return
        try:
            view.on_ground(*hit)
        except Exception as e:  # noqa: BLE001
            view.notify("Cannot do that", str(e), error=True)
