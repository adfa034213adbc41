"""The Model tab: the sampler knobs (the workspace's settings), the cost of a rollout, "Roll out", the
rollout itself: its progress, its frustums, the timeline and the frame and metrics at the scrubbed step; and the
model card's summary and headline figures (``server.card``; the page's Model card panel has the rest)."""
from __future__ import annotations

import math
import threading

import numpy as np

from nwm.diffusion import SAMPLERS, TIMESTEP_SPACINGS
from server import paths
from server.limits import request_limits
from server.scene import draw
from server.scene.base import ViewBase

PAGE_FIRST_S = 1.5  # the longest the scene waits for a following page to show a finished rollout
BLOCKS = ["1", "2", "4", "8"]  # predictions per hop offered; past the trained time shifts a rollout warns
MODEL_DEFAULT = "model default"
SPACING_CHOICES = [MODEL_DEFAULT, *TIMESTEP_SPACINGS]  # the sampler's timestep spacing (nwm.diffusion.Sampler)


def spacing_setting(choice: str) -> str | None:
    """The workspace's timestep spacing for a menu choice: None leaves it to the model."""
    return None if choice == MODEL_DEFAULT else choice


def card_markdown(card: dict) -> str:
    """The hosted model's card for the scene: its summary and headline figures, each in one line, or the
    sentence that says why it has none."""
    if not card:
        return "**Model card**: shown once the model's weights are loaded."
    parts = [f"**{card.get('name', 'model')}**: {card.get('summary', '')}"]
    figures = card.get("headline") or []
    if figures:
        parts.append("**Headline figures**\n" + "\n".join(f"- {f['name']}: {f['said']} (*{f['verdict']}*)"
                                                        for f in figures))
    else:
        parts.append(card.get("headline_note") or "No headline figures.")
    parts.append("*Lineage, limits and the raw record: the page's Model card panel.*")
    return "\n\n".join(parts)


def select_value(dropdown, value) -> None:
    """Show a value set through the API even when the dropdown does not offer it (instead of showing
    another one, which the next knob change would push back)."""
    value = str(value)
    if value not in dropdown.options:
        dropdown.options = sorted({*dropdown.options, value}, key=int)
    dropdown.value = value


class ModelTab(ViewBase):
    def build_model_tab(self) -> None:
        gui, ex = self.client.gui, self.explorer
        self.frustums: dict[int, object] = {}
        self.awaiting_page: str | None = None   # a finished rollout the page shows before the scene draws it
        limits = self.limits = request_limits(ex.settings)   # the API's own bounds (GET /api/options)
        self.dd_sampler = gui.add_dropdown("Sampler", SAMPLERS, initial_value=ex.settings.default_sampler)
        self.sl_steps = gui.add_slider("Denoising steps", *limits["steps"].bounds, 1,
                                       ex.settings.default_sampler_steps)
        self.dd_spacing = gui.add_dropdown("Timestep spacing", SPACING_CHOICES, initial_value=MODEL_DEFAULT)
        self.dd_skip = gui.add_dropdown("Time skip", ["1", "2", "4"], initial_value="1")
        self.dd_block = gui.add_dropdown("Predictions per hop", BLOCKS, initial_value="1")
        self.sl_samples = gui.add_slider("Samples", *limits["samples"].bounds, 1, 1)
        self.num_seed = gui.add_number("Seed (-1 = fresh)", -1, min=-1, max=limits["seed"].bounds[1], step=1)

        @self.guarded
        def settings_changed(event) -> None:
            seed = int(self.num_seed.value)
            ex.update_settings(self.ws, sampler=self.dd_sampler.value, steps=int(self.sl_steps.value),
                               timestep_spacing=spacing_setting(self.dd_spacing.value),
                               time_skip=int(self.dd_skip.value), block=int(self.dd_block.value),
                               samples=int(self.sl_samples.value),
                               seed=None if seed < 0 else seed)
        for knob in (self.dd_sampler, self.sl_steps, self.dd_spacing, self.dd_skip, self.dd_block, self.sl_samples,
                     self.num_seed):
            knob.on_update(settings_changed)

        self.md_cost = gui.add_markdown("")

        @gui.add_button("Roll out", color="blue").on_click
        @self.guarded
        def _(event) -> None:
            ex.workspace_rollout(self.ws)

        self.progress = gui.add_progress_bar(0.0, visible=False)
        self.sl_frame = gui.add_slider("Timeline", 0, 1, 1, 0, disabled=True)

        @self.sl_frame.on_update
        @self.guarded
        def _(event) -> None:
            ex.set_frame(self.ws, int(self.sl_frame.value))

        self.img_view = gui.add_image(np.zeros((64, 192, 3), np.uint8), label="imagined | truth | difference")
        self.img_curve = gui.add_image(np.full((120, 300, 3), 255, np.uint8), label="hallucination meter")
        self.md_metrics = gui.add_markdown("")
        with gui.add_folder("Model card"):
            self.md_card = gui.add_markdown(card_markdown({}))
        self.card_shown: tuple | None = None

    def show_card(self) -> None:
        """The hosted model's summary and headline figures, rewritten when the hosted model changes."""
        card = self.explorer.engine.card
        key = (card.get("name"), len(card.get("headline") or []), bool(card))
        if key != self.card_shown:
            self.card_shown = key
            self.md_card.content = card_markdown(card)

    def sync_model(self) -> None:
        s = self.ws.settings
        self.dd_sampler.value = s.sampler
        self.sl_steps.value = int(self.limits["steps"].clamp(s.steps))
        self.dd_spacing.value = s.timestep_spacing or MODEL_DEFAULT
        select_value(self.dd_skip, s.time_skip)
        select_value(self.dd_block, s.block)
        self.sl_samples.value = int(min(s.samples, self.sl_samples.max))
        self.num_seed.value = -1 if s.seed is None else s.seed
        self.show_card()

    def update_cost(self) -> None:
        ws, ex = self.ws, self.explorer
        self.show_card()   # the card appears once the weights are loaded, as the cost does once they are measured
        if not ex.ready:   # the unit cost (one forward pass) is measured at the end of the start-up
            self.md_cost.content = "Cost: estimated once the model is ready (it measures its speed at start-up)."
            return
        n, cost = ex.path_cost(ws)
        block = ws.settings.block
        self.md_cost.content = (f"Cost ≈ **{cost:.1f} s**: {n} predictions"
                                f"{f' in hops of {block}' if block > 1 else ''} × "
                                f"{ws.settings.steps} denoising steps × {ws.settings.samples} samples "
                                f"({ex.engine.forward_ms:.0f} ms per forward at batch 1).")

    # ------------------------------------------------------------------ the rollout's events
    def on_rollout_started(self, data: dict) -> None:
        self.clear_rollout()
        self.progress.visible = True
        self.progress.value = 0.0
        self.md_status.content = f"Rolling out {data.get('n')} predictions (seed {data.get('seed')})…"

    def on_rollout_frame(self, data: dict) -> None:
        self.progress.value = min(100.0, 100.0 * (data["step"] + 1) / max(int(data["n"]), 1))

    def on_rollout_done(self, data: dict) -> None:
        """Draw the finished rollout; when a page follows the workspace, once it has shown the frames (or after
        ``PAGE_FIRST_S``): without a GPU the scene's iframe renders on the page's main thread, and drawing 16
        frustums there first held the page's frames back by 0.3-0.7 s (docs/performance.md)."""
        self.progress.visible = False
        if not self.ws.pages:
            self.draw_rollout()
            return
        self.awaiting_page = data["rollout_id"]
        timer = threading.Timer(PAGE_FIRST_S, self.on_rollout_shown, args=({"rollout_id": data["rollout_id"]},))
        timer.daemon = True
        timer.start()

    def on_rollout_shown(self, data: dict) -> None:
        with self.lock:
            if self.awaiting_page is not None and self.awaiting_page == data.get("rollout_id"):
                self.awaiting_page = None
                self.draw_rollout()

    def on_rollout_failed(self, data: dict) -> None:
        self.progress.visible = False
        self.md_status.content = f"Rollout {data.get('status')}: {data.get('error')}"

    # ------------------------------------------------------------------ drawing
    def current_rollout(self):
        ws = self.ws
        return self.explorer.engine.results.get(ws.rollout_id) if ws.rollout_id else None

    def clear_rollout(self) -> None:
        self.client.scene.remove_by_name("/rollout")
        self.frustums = {}
        self.sl_frame.disabled = True

    def draw_rollout(self) -> None:
        ex, ws = self.explorer, self.ws
        result = self.current_rollout()
        if result is None:
            return
        self.clear_rollout()
        with self.client.atomic():
            self.frustums = draw.draw_rollout(self.client.scene, result)
            draw.set_rollout_aside(self.client.scene, self.planning_drawn)
            for i, frustum in self.frustums.items():
                self.clickable(frustum, lambda i=i: ex.set_frame(ws, i))
        with self.synced():
            self.sl_frame.max = max(result.n_pred - 1, 1)
            self.sl_frame.value = min(ws.frame, result.n_pred - 1)
            self.sl_frame.disabled = False
        if result.psnr:
            self.img_curve.image = draw.plot_curve({
                "psnr": (result.psnr, (220, 60, 40), 5.0, 35.0),
                "ssim": ([s * 30 + 5 for s in result.ssim], (40, 90, 220), 5.0, 35.0)},
                title="PSNR (red, 5-35 dB), SSIM (blue, 0-1) per step")
        t = result.timing
        self.md_status.content = (f"Rollout `{result.id}` seed **{result.spec.seed}**: {result.n_pred} predictions in "
                                  f"{t.get('request_to_last_frame_ms', t.get('compute_ms', 0)):.0f} ms"
                                  + (f"  \n⚠ {result.warning}" if result.warning else ""))
        self.show_frame()

    def show_frame(self) -> None:
        result = self.current_rollout()
        if result is None:
            return
        i = min(self.ws.frame, result.n_pred - 1)
        draw.highlight_frustum(self.frustums, i)
        tiles = [result.pred[0, i]]
        if result.truth is not None:
            tiles += [result.truth[i], result.image("diff", i)]
        self.img_view.image = draw.tiles_x3(tiles)
        with self.synced():
            self.sl_frame.value = i
        d = result.pred_steps[i]
        a = paths.model_actions(d, self.explorer.engine.spacing)
        m = f"PSNR {result.psnr[i]:.1f} dB, SSIM {result.ssim[i]:.3f}" if result.psnr else "no truth (unknown environment)"
        spread = f", spread {result.spread[i]:.1f}" if result.spread else ""
        self.md_metrics.content = (f"**Step {i + 1}/{result.n_pred}** — action dx {d[0]:+.2f} m, dy {d[1]:+.2f} m, "
                                   f"dyaw {math.degrees(d[2]):+.0f}°  (model: {a[0]:+.2f}, {a[1]:+.2f}, {a[2]:+.2f})"
                                   f"  \n{m}{spread}")
