"""What every tab of a client's view shares: its client, its workspace, notifications and the guard
that keeps GUI callbacks from crashing the scene or echoing the view's own updates."""
from __future__ import annotations

import contextlib
import functools
import logging
import threading

log = logging.getLogger("nwm.server.scene")


class ViewBase:
    """One viser client bound to one workspace; the tab mixins (``tab_*.py``) add its controls."""

    def __init__(self, scene, client):
        self.scene, self.client, self.ws = scene, client, None
        self.explorer = scene.explorer
        self.lock = threading.RLock()
        self.syncing = False  # True while the view sets its own controls: their callbacks then do nothing
        self.planning_drawn = False  # a fan or a population is drawn: the rollout steps back (draw.set_rollout_aside)

    @contextlib.contextmanager
    def synced(self):
        """Set controls from the workspace without their callbacks pushing the values back."""
        self.syncing = True
        try:
            yield
        finally:
            self.syncing = False

    def guarded(self, fn):
        """A GUI callback that is skipped while syncing and shows its errors instead of raising."""
        @functools.wraps(fn)
        def wrapped(event=None):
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
