"""The Export tab: download the workspace's rollout as a GIF or mp4, or save it as a session the page
can open."""
from __future__ import annotations

from server.scene.base import ViewBase


class ExportTab(ViewBase):
    def build_export_tab(self) -> None:
        gui, ex = self.client.gui, self.explorer

        def download_button(label: str, fmt: str) -> None:
            @gui.add_button(label).on_click
            @self.guarded
            def _(event) -> None:
                result = ex.engine.results.get(self.rollout_to_export())
                from server.export import export_rollout
                path = export_rollout(result, fmt, ex.exports_dir)
                self.client.send_file_download(path.name, path.read_bytes())
                self.md_export.content = f"Exported `{path.name}` ({path.stat().st_size // 1024} KiB)."
        download_button("Download GIF", "gif")
        download_button("Download mp4", "mp4")

        @gui.add_button("Save session").on_click
        @self.guarded
        def _(event) -> None:
            doc = ex.session_of(self.rollout_to_export(), "viser session", self.ws.frame, self.ws)
            sid = ex.sessions.save(doc)
            self.ws.emit("session_saved", session_id=sid)
            self.md_export.content = f"Saved session `{sid}`. Open it at `/?session={sid}&frame={self.ws.frame}`."

        self.md_export = gui.add_markdown("")

    def rollout_to_export(self) -> str:
        if not self.ws.rollout_id:
            raise RuntimeError("Roll out a path first.")
        return self.ws.rollout_id
