"""A/B: two checkpoints or two sampler settings on one trajectory (side-by-side strips, error curves).
Both sides share the start, the path and (unless given) one seed."""
from __future__ import annotations

import secrets
import time
from typing import Callable, Optional

import numpy as np

from server import responses as R
from server.engine import RolloutResult, RolloutSpec, image_metrics
from server.errors import ExplorerError
from server.explorer.specs import PathSpec, fresh_seed
from server.jobs import Job
from server.schemas import ABArm
from server.workspace import Workspace


class AB:
    """The explorer's A/B comparisons (a mixin of :class:`server.explorer.Explorer`)."""

    def known_models(self) -> set[str]:
        from server.model_host import available_models
        return {m["name"] for m in available_models()} | set(self.engine.loaded_names())

    def check_model(self, name: Optional[str]) -> None:
        known = self.known_models()
        if name and name not in known:
            raise ExplorerError(404, f"No model named {name!r}; available: {sorted(known)}.")

    def ab_specs(self, path: PathSpec, a: ABArm, b: ABArm) -> tuple[RolloutSpec, RolloutSpec]:
        """Two specs on one path. Without seeds both sides share one fresh seed."""
        seed = fresh_seed()
        specs = []
        for arm in (a, b):
            self.check_model(arm.model)
            settings = arm.settings if arm.settings.seed is not None else arm.settings.model_copy(update={"seed": seed})
            specs.append(self.spec_from(path, settings, arm.model))
        return specs[0], specs[1]

    def submit_ab(self, path: PathSpec, a: ABArm, b: ABArm, owner: Optional[str] = None,
                  on_done: Optional[Callable[[Job], None]] = None) -> Job:
        self.check_ready()
        spec_a, spec_b = self.ab_specs(path, a, b)

        def fn(ctx):
            t0 = time.perf_counter()
            results = []
            for k, spec in enumerate((spec_a, spec_b)):
                orig = ctx.progress

                def progress(done, total, message="", _k=k, _orig=orig, **data):
                    _orig(_k * total + done, 2 * total, f"{'AB'[_k]}: {message}", **data)
                sub = type("Ctx", (), {"progress": staticmethod(progress), "check": staticmethod(ctx.check)})()
                results.append(self.engine.rollout(sub, spec))
            labels = [arm.label or self._arm_label(r) for arm, r in zip((a, b), results)]
            out = self._ab_out(results, labels)
            out.timing = R.JobTiming(compute_ms=round((time.perf_counter() - t0) * 1000, 1))
            self.ab_results.put(out.id, out)
            return out.model_dump(mode="json", exclude_unset=True)   # the job's result, as the API sends it
        return self.queue.submit("ab", fn, owner=owner, estimate_s=self.estimate(spec_a) + self.estimate(spec_b),
                                 on_done=on_done)

    @staticmethod
    def _arm_label(result: RolloutResult) -> str:
        """What an A/B arm ran: the spacing as resolved, so a model-default arm reads like an explicit one."""
        spec = result.spec
        block = f" · block {spec.block}" if spec.block > 1 else ""
        return (f"{spec.model} · {spec.sampler} {spec.sampler_steps} steps ({result.timestep_spacing}) · "
                f"skip {spec.time_skip}{block}")

    @staticmethod
    def _ab_out(results: list[RolloutResult], labels: list[str]) -> R.ABOut:
        ra, rb = results
        m = min(ra.n_pred, rb.n_pred)
        psnr_ab = ssim_ab = []
        if m and ra.pred.shape[2:] == rb.pred.shape[2:]:
            psnr_ab, ssim_ab = image_metrics(ra.pred[0, :m], rb.pred[0, :m])
        mean = lambda v: round(float(np.mean(v)), 3) if len(v) else None
        summary = R.ABSummary(mean_psnr_a=mean(ra.psnr), mean_psnr_b=mean(rb.psnr), mean_ssim_a=mean(ra.ssim),
                              mean_ssim_b=mean(rb.ssim), mean_psnr_a_vs_b=mean(psnr_ab))
        if ra.psnr and rb.psnr:
            summary.closer_to_truth = "a" if np.mean(ra.psnr) > np.mean(rb.psnr) else "b"
        arm = lambda r, label: R.ABArmOut(label=label, model=r.spec.model, rollout_id=r.id, rollout=r.to_response())
        return R.ABOut(id="ab-" + secrets.token_hex(6), a=arm(ra, labels[0]), b=arm(rb, labels[1]),
                       curves=R.ABCurves(psnr_a=ra.psnr, psnr_b=rb.psnr, ssim_a=ra.ssim, ssim_b=rb.ssim,
                                         psnr_a_vs_b=psnr_ab, ssim_a_vs_b=ssim_ab),
                       truth=R.RolloutTruth(**(ra.truth_info or {"kind": "none"})), summary=summary)

    def workspace_ab(self, ws: Workspace, a: ABArm, b: ABArm) -> Job:
        with ws.lock:
            if not ws.waypoints:
                raise ExplorerError(422, "Draw a path first: click at least one waypoint on the ground.")
            path = PathSpec(source=ws.source, start=ws.start.tolist(), waypoints=list(ws.waypoints), speed=ws.speed)
        ws.emit("ab_started")

        def on_done(job):
            if job.status == "done":
                ws.emit("ab_done", ab_id=job.result["id"], job_id=job.id)
            else:
                ws.emit("ab_failed", job_id=job.id, status=job.status, error=job.error)
        return self.submit_ab(path, a, b, owner=ws.id, on_done=on_done)
