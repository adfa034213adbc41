"""The A/B tab: the drawn path rolled out by two models or sampler settings with one seed; both strips
side by side with the truth, and their PSNR to the truth per step."""
from __future__ import annotations

import numpy as np

from nwm.diffusion import SAMPLERS
from server.explorer.edits import validated
from server.scene import draw
from server.limits import request_limits
from server.schemas import ABArm
from server.scene.base import ViewBase

HOSTED = "hosted"   # the arm's model menu: "hosted: NAME" follows the hosted model through a switch


def other_sampler(kind: str) -> str:
    """The sampler arm B compares ``kind`` with by default."""
    return next(s for s in SAMPLERS if s != kind)


class ABTab(ViewBase):
    def build_ab_tab(self) -> None:
        gui, ex = self.client.gui, self.explorer
        self.ab_id = None
        steps = request_limits(ex.settings)["steps"].bounds   # the API's own bounds (GET /api/options)
        models = self.ab_model_options()
        # Both arms start at the server's default steps (GET /api/options' defaults), so the default comparison
        # costs what a rollout does: A with the Model tab's sampler, B with the other one at the same steps.
        default_steps = ex.settings.default_sampler_steps
        self.dd_model_a = dd_model_a = gui.add_dropdown("A: model", models, initial_value=models[0])
        self.sl_ab_steps_a = gui.add_slider("A: denoising steps", *steps, 1, default_steps)
        self.dd_model_b = dd_model_b = gui.add_dropdown("B: model", models, initial_value=models[0])
        self.dd_ab_sampler_b = gui.add_dropdown("B: sampler", SAMPLERS,
                                                initial_value=other_sampler(ex.settings.default_sampler))
        self.sl_ab_steps_b = gui.add_slider("B: denoising steps", *steps, 1, default_steps)

        @gui.add_button("Compare A/B on the drawn path").on_click
        @self.guarded
        def _(event) -> None:
            s = self.ws.settings
            arm = lambda model, sampler, steps: validated(
                ABArm, model=None if model.startswith(HOSTED) else model,
                settings={"sampler": sampler, "steps": int(steps), "timestep_spacing": s.timestep_spacing,
                          "time_skip": s.time_skip, "block": s.block})
            ex.workspace_ab(self.ws, arm(dd_model_a.value, self.dd_sampler.value, self.sl_ab_steps_a.value),
                            arm(dd_model_b.value, self.dd_ab_sampler_b.value, self.sl_ab_steps_b.value))
            self.md_ab.content = "A/B queued…"

        self.sl_ab_frame = gui.add_slider("A/B frame", 0, 1, 1, 0, disabled=True)
        self.sl_ab_frame.on_update(self.guarded(self.show_ab_frame))
        self.img_ab = gui.add_image(np.zeros((64, 192, 3), np.uint8), label="A | B | truth")
        self.img_ab_curve = gui.add_image(np.full((120, 300, 3), 255, np.uint8), label="PSNR to truth: A, B")
        self.md_ab = gui.add_markdown("Draw a path, pick two models or sampler settings (one seed), compare.")

    def ab_model_options(self) -> list[str]:
        """The arms' model menu: the hosted model by name first ("hosted: NAME"), then every other one known."""
        hosted = self.explorer.engine.card.get("name")
        others = sorted(self.explorer.known_models() - {hosted})
        return [f"{HOSTED}: {hosted}" if hosted else HOSTED, *others]

    def sync_ab_models(self) -> None:
        """After a switch of the hosted model: the menu names the new one; an arm on the hosted model stays on it.
        Under the view's lock: a "model" event's call and another must not interleave, the later one's menus last."""
        with self.lock:
            options = self.ab_model_options()
            for dd in (self.dd_model_a, self.dd_model_b):
                if tuple(dd.options) != tuple(options):
                    chosen = options[0] if dd.value.startswith(HOSTED) or dd.value not in options else dd.value
                    with self.synced():
                        dd.options = options
                        dd.value = chosen

    def on_ab_done(self, data: dict) -> None:
        self.ab_id = data["ab_id"]
        self.draw_ab()

    def on_ab_failed(self, data: dict) -> None:
        self.md_ab.content = f"A/B {data.get('status')}: {data.get('error')}"

    def _ab_rollouts(self):
        ex = self.explorer
        res = ex.ab_results.get(self.ab_id or "")
        if res is None:
            return None, None, None
        return res, ex.engine.results.get(res.a.rollout_id), ex.engine.results.get(res.b.rollout_id)

    def draw_ab(self) -> None:
        res, ra, rb = self._ab_rollouts()
        if ra is None or rb is None:
            return
        n = min(ra.n_pred, rb.n_pred)
        with self.synced():
            self.sl_ab_frame.max = max(n - 1, 1)
            self.sl_ab_frame.value = 0
            self.sl_ab_frame.disabled = n < 2
        curves = res.curves
        if curves.psnr_a and curves.psnr_b:
            self.img_ab_curve.image = draw.plot_curve({"A": (curves.psnr_a, (220, 60, 40), 5.0, 35.0),
                                                       "B": (curves.psnr_b, (40, 90, 220), 5.0, 35.0)},
                                                      title="PSNR to truth per step: A red, B blue (5-35 dB)")
        sm = res.summary
        fmt = lambda v: "-" if v is None else f"{v:.2f}"
        self.md_ab.content = (f"**A** {res.a.label}  \n**B** {res.b.label}  \n"
                              f"mean PSNR to truth A {fmt(sm.mean_psnr_a)} / B {fmt(sm.mean_psnr_b)} dB; "
                              f"A vs B {fmt(sm.mean_psnr_a_vs_b)} dB")
        self.show_ab_frame()

    def show_ab_frame(self, event=None) -> None:
        res, ra, rb = self._ab_rollouts()
        if ra is None or rb is None:
            return
        i = min(int(self.sl_ab_frame.value), ra.n_pred - 1, rb.n_pred - 1)
        tiles = [ra.pred[0, i], rb.pred[0, i]] + ([ra.truth[i]] if ra.truth is not None else [])
        if tiles[0].shape == tiles[1].shape:
            self.img_ab.image = draw.tiles_x3(tiles)
