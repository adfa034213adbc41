"""Rollout specs: a path (drawn waypoints, per-step actions, or a dataset's recorded motion) from a source
and a start, with the settings, checked against the server's limits and queued for the model worker."""
from __future__ import annotations

import secrets
import time
from dataclasses import dataclass
from typing import Callable, Optional

import numpy as np

from nwm.data import actions as A
from server import paths
from server.engine import RolloutResult, RolloutSpec
from server.errors import ExplorerError
from server.jobs import Job
from server.schemas import DatasetSource, PathPreview, SamplerSettings, Source, WorldSource
from server.sources import get_map
from server.workspace import Workspace


def fresh_seed() -> int:
    return secrets.randbelow(2**31 - 1)


@dataclass
class PathSpec:
    """Where a rollout starts and the way it goes: exactly one of drawn ``waypoints`` (resampled at the
    world's step length x ``speed``), per-step ``actions``, or ``replay_steps`` recorded steps of a dataset."""
    source: Source
    start: list
    waypoints: Optional[list] = None
    actions: Optional[list] = None
    replay_steps: Optional[int] = None
    speed: float = 1.0


def path_unit(settings: SamplerSettings) -> int:
    """Frames per hop of a rollout with these settings: a drawn path is cut to a multiple of it."""
    return settings.time_skip * settings.block


class Specs:
    """The explorer's rollouts (a mixin of :class:`server.explorer.Explorer`)."""

    def model_name(self) -> str:
        return self.engine.card.get("name", "model")

    def spec_from(self, path: PathSpec, settings: SamplerSettings, model: Optional[str] = None) -> RolloutSpec:
        """The spec of rolling ``path`` out with ``settings`` on ``model`` (default: the hosted one)."""
        if settings.samples > self.settings.max_samples:
            raise ExplorerError(422, f"samples = {settings.samples} is more than this server allows "
                                     f"({self.settings.max_samples}).")
        if path.replay_steps is not None:
            return self.dataset_replay_spec(path.source, path.replay_steps, settings, model)
        source, start = path.source, np.asarray(path.start, np.float64)
        if isinstance(source, DatasetSource):   # the frame's recorded pose is the start
            start = self.engine.datasets.start_pose(source, self.engine.image_size)
        elif isinstance(source, WorldSource):
            get_map(source.family, source.seed)  # an unknown map is a 404 now, not in the worker
        start[2] = A.wrap_angle(start[2])
        steps = (self._drawn_steps(start, path.waypoints, path.speed, settings) if path.waypoints is not None
                 else self._given_steps(path.actions, settings))
        if len(steps) // settings.time_skip > self.settings.max_rollout_steps:
            raise ExplorerError(422, f"{len(steps) // settings.time_skip} predictions is more than this server "
                                     f"allows ({self.settings.max_rollout_steps}); shorten the path.")
        return RolloutSpec(model=model or self.model_name(), source=source, start=[float(v) for v in start],
                           steps=np.round(steps, 9).tolist(), sampler=settings.sampler,
                           sampler_steps=settings.steps, timestep_spacing=settings.timestep_spacing,
                           time_skip=settings.time_skip, block=settings.block, feedback=settings.feedback,
                           samples=settings.samples, seed=settings.seed if settings.seed is not None else fresh_seed())

    def _drawn_steps(self, start, waypoints, speed: float, settings: SamplerSettings) -> np.ndarray:
        steps, _ = self.path_steps(start, waypoints, speed, settings.time_skip, settings.block)
        if len(steps) == 0:
            unit = path_unit(settings)
            raise ExplorerError(422, f"The drawn path is shorter than one step ({self.engine.spacing * speed:.2f} m"
                                     f"{' x ' + str(unit) + ' (time skip x block)' if unit > 1 else ''}): add "
                                     "waypoints further away.")
        return steps

    @staticmethod
    def _given_steps(actions, settings: SamplerSettings) -> np.ndarray:
        steps = np.asarray(actions, np.float64).reshape(-1, 3)
        time_skip, block = settings.time_skip, settings.block
        if len(steps) % time_skip:
            raise ExplorerError(422, f"time skip {time_skip} must divide the number of actions ({len(steps)}).")
        if (len(steps) // time_skip) % block:
            raise ExplorerError(422, f"block {block} must divide the number of predictions "
                                     f"({len(steps) // time_skip}).")
        return steps

    def dataset_replay_spec(self, ref: DatasetSource, n_steps: int, settings: SamplerSettings,
                            model: Optional[str] = None) -> RolloutSpec:
        """Replay the recorded motion of a dataset trajectory from frame ``t``: the recorded per-frame
        relative poses become the actions; the truth is the recorded frames. ``n_steps`` predictions are cut
        to whole hops of the settings' block (at least one)."""
        n_steps = max(n_steps // settings.block, 1) * settings.block
        steps = self.engine.datasets.recorded_steps(ref, n_steps * settings.time_skip, self.engine.image_size)
        replay = DatasetSource(name=ref.name, traj=ref.traj, t=ref.t, replay=True)
        return self.spec_from(PathSpec(source=replay, start=[0.0, 0.0, 0.0], actions=steps.tolist()), settings,
                              model)

    def path_steps(self, start, waypoints, speed: float, time_skip: int, block: int):
        """A drawn path -> (metric per-step relative poses (T, 3), world poses (T, 3)) at the world's step
        length x ``speed``: at most the server's prediction cap, cut to whole hops of time_skip x block."""
        return paths.polyline_to_steps(start, waypoints, self.engine.spacing, speed,
                                       self.settings.max_rollout_steps * time_skip, multiple_of=time_skip * block)

    def path_preview(self, ws: Workspace) -> PathPreview:
        with ws.lock:
            if not ws.waypoints:
                return PathPreview()
            s = ws.settings
            steps, poses = self.path_steps(ws.start, ws.waypoints, ws.speed, s.time_skip, s.block)
            zones, circles = [list(z) for z in ws.forbidden], [list(c) for c in ws.circles]
            start, source = list(ws.start), ws.source
        walls = (paths.wall_frames(start, poses, get_map(source.family, source.seed))
                 if isinstance(source, WorldSource) else [])
        return PathPreview(steps=steps.tolist(), poses=poses.tolist(),
                           actions=paths.model_actions(steps, self.engine.spacing).tolist() if len(steps) else [],
                           violations=paths.zone_violations(steps, poses, zones, circles), walls=walls)

    def path_cost(self, ws: Workspace, preview: Optional[PathPreview] = None) -> tuple[int, float]:
        """(predictions, estimated seconds) of rolling the workspace's drawn path (``preview``, when already
        made) out with its settings: the cost model calibrated by the rollouts this server has timed, the
        one estimate the page and the scene both show."""
        s = ws.settings
        n = max(len((preview or self.path_preview(ws)).steps) // s.time_skip, 1)
        return n, round(self.queue.calibrated("rollout", self.engine.cost_s(n, s.steps, s.samples, s.block)), 3)

    def estimate(self, spec: RolloutSpec) -> float:
        return self.engine.cost_s(len(spec.steps) // spec.time_skip, spec.sampler_steps, spec.samples, spec.block)

    def check_ready(self) -> None:
        if not self.ready:
            raise ExplorerError(503, "The model is still loading; try again in a few seconds.")

    def submit_rollout(self, spec: RolloutSpec, *, seeded: bool, owner: Optional[str] = None,
                       on_progress: Optional[Callable[[float, str, Optional[int]], None]] = None,
                       on_done: Optional[Callable[[Job], None]] = None) -> Job:
        """Queue a rollout. Only seeded requests are cached (an unseeded one got a fresh seed). ``on_progress(
        fraction, message, frame)`` follows the job's progress: ``frame`` the prediction just made, None within one
        (a slow model's denoising steps)."""
        self.check_ready()

        def fn(ctx):
            if on_progress is not None:
                orig = ctx.progress

                def progress(done, total, message="", **data):
                    orig(done, total, message, **data)
                    on_progress(done / total, message, data.get("step"))
                ctx.progress = progress
            return self.engine.rollout(ctx, spec)
        return self.queue.submit("rollout", fn, owner=owner, cache_key=("rollout:" + spec.key()) if seeded else None,
                                 estimate_s=self.estimate(spec), on_done=on_done)

    def result_of(self, job: Job) -> Optional[RolloutResult]:
        result = job.result
        if isinstance(result, RolloutResult):
            self.engine.results.put(result.id, result)   # a cache hit re-registers an evicted result
        return result

    # ------------------------------------------------------------------ on a workspace
    def workspace_rollout(self, ws: Workspace) -> Job:
        with ws.lock:
            if not ws.waypoints:
                raise ExplorerError(422, "Draw a path first: click at least one waypoint on the ground.")
            settings = ws.settings
            path = PathSpec(source=ws.source, start=ws.start.tolist(), waypoints=list(ws.waypoints), speed=ws.speed)
        return self.run_for_workspace(ws, self.spec_from(path, settings), seeded=settings.seed is not None)

    def workspace_replay(self, ws: Workspace, n_steps: int) -> Job:
        """Replay the recorded motion of the workspace's dataset trajectory from its start frame."""
        with ws.lock:
            if not ws.dataset:
                raise ExplorerError(409, "Pick a dataset start frame first (a dataset, a trajectory and a frame).")
            ref, settings = DatasetSource(**ws.dataset.model_dump()), ws.settings
        spec = self.dataset_replay_spec(ref, n_steps, settings)
        self.show_path(ws, [p[:2] for p in paths.steps_to_poses(spec.start, spec.steps)], "replay")
        return self.run_for_workspace(ws, spec, seeded=settings.seed is not None)

    def run_for_workspace(self, ws: Workspace, spec: RolloutSpec, seeded: bool, frame: int = 0) -> Job:
        submitted = time.perf_counter()
        n_pred = len(spec.steps) // spec.time_skip
        ws.emit("rollout_started", seed=spec.seed, n=n_pred)

        def on_done(job: Job):
            if job.status == "done":
                result = self.result_of(job)
                result.timing["request_to_last_frame_ms"] = round((time.perf_counter() - submitted) * 1000, 2)
                with ws.lock:
                    ws.rollout_id, ws.frame, ws.job_id = result.id, min(frame, result.n_pred - 1), None
                ws.emit("rollout_done", rollout_id=result.id, job_id=job.id, cached=job.cached, seed=spec.seed)
            else:
                with ws.lock:
                    ws.job_id = None
                ws.emit("rollout_failed", job_id=job.id, status=job.status, error=job.error)

        def on_progress(fraction: float, message: str, frame: Optional[int]):
            if frame is None:
                ws.emit("rollout_progress", progress=round(fraction, 4), message=message)
            else:
                ws.emit("rollout_frame", step=frame, n=n_pred)
        job = self.submit_rollout(spec, seeded=seeded, owner=ws.id, on_progress=on_progress, on_done=on_done)
        with ws.lock:
            if not job.done:
                ws.job_id = job.id
        return job
