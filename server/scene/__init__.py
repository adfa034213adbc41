"""The viser scene: the map in 3D, the start pose, click-to-draw waypoints (drag to edit), the path,
frustums along the rollout carrying the imagined frames with the truth beside them, a timeline, live
drive, policy-sample fans and CEM populations, forbidden zones, and the GUI knobs.

One ``ViserServer`` on 127.0.0.1 (ephemeral port) is reverse-proxied under ``/viser/`` (``host.py``).
Every viser client is attached to a workspace (``server.workspace``): the page's tab links its iframe's
socket through ``/viser/ws/<workspace>``; a bare client gets a workspace of its own. All drawing is per
client (``client.scene`` / ``client.gui``, ``view.py``), so several tabs do not see each other's paths.
Each GUI tab is one module (``tab_*.py``, each control beside its callback); the nodes they draw are in
``draw.py``, clicks in ``picking.py``.
"""
from server.scene.draw import plot_curve
from server.scene.host import ExplorerScene
from server.scene.view import ClientView

__all__ = ["ClientView", "ExplorerScene", "plot_curve"]
