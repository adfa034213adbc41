"""The explorer's operations, shared by the HTTP routers and the viser scene (so every feature is
reachable from both): building rollout specs, submitting them to the model worker, workspace edits,
live drive, sessions and export."""
from __future__ import annotations

import logging
import secrets
import time
from typing import Optional

import numpy as np

from nwm.diffusion import DEFAULT_SAMPLER_KIND, DEFAULT_SAMPLER_STEPS
from nwm.data import actions as A
from server import paths
from server.cache import BoundedCache
from server.engine import Engine, RolloutSpec
from server.errors import ExplorerError
from server.jobs import Job, JobQueue
from server.schemas import SessionDoc
from server.sessions import SessionStore
from server.workspace import Workspace, Workspaces

log = logging.getLogger("nwm.server")
MAX_AB_RESULTS = 32


def path_unit(settings: dict) -> int:
    """Frames per hop of a rollout with these settings: a drawn path is cut to a multiple of it."""
    return int(settings.get("time_skip", 1)) * int(settings.get("block", 1))


RequestError = ExplorerError  # the viser scene's name for it, until the scene moves to server.errors


def fresh_seed() -> int:
    return secrets.randbelow(2**31 - 1)


class Explorer:
    def __init__(self, settings):
        self.settings = settings
        self.engine = Engine(settings)
        self.queue = JobQueue(settings.queue_size, settings.job_timeout_s, settings.torch_threads,
                              settings.retry_after_s, cache_size=settings.result_cache)
        self.workspaces = Workspaces(factory=self._new_workspace)
        self.sessions = SessionStore(settings.data_path / "sessions")
        self.exports_dir = settings.data_path / "exports"
        self.scene = None            # server.scene.ExplorerScene when viser runs
        self.planner = None          # server.planning_host.PlanningHost when nwm.planning exists
        self.ab_results: BoundedCache[str, dict] = BoundedCache(MAX_AB_RESULTS)
        self.started = time.time()

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> None:
        self.queue.start(init=self.engine.load)

    def stop(self) -> None:
        self.queue.stop()

    @property
    def ready(self) -> bool:
        return self.queue.ready.is_set() and self.engine.wm is not None and self.queue.alive

    def _new_workspace(self, wid: str) -> Workspace:
        ws = Workspace(wid)
        ws.settings["sampler"] = self.settings.default_sampler
        ws.settings["steps"] = self.settings.default_sampler_steps
        self._place_start(ws, seed=0)
        return ws

    @staticmethod
    def _place_start(ws: Workspace, seed: int) -> None:
        from server.engine import get_map
        m = get_map(ws.family, ws.seed)
        ws.start = m.sample_free_poses(1, np.random.default_rng([ws.seed, seed]), clearance=0.6)[0]

    # ------------------------------------------------------------------ specs
    def model_name(self) -> str:
        return self.engine.card.get("name", "model")

    def spec_from(self, *, source: dict, start, waypoints=None, actions=None, speed: float = 1.0,
                  settings: dict) -> RolloutSpec:
        time_skip, block = int(settings.get("time_skip", 1)), int(settings.get("block", 1))
        samples = int(settings.get("samples", 1))
        if samples > self.settings.max_samples:
            raise ExplorerError(422, f"samples = {samples} is more than this server allows "
                               f"({self.settings.max_samples}).")
        start = np.asarray(start, np.float64)
        if "dataset" in source:
            ref = source["dataset"]
            start = self.engine.datasets.start_pose(ref, self.engine.image_size)
            source = {"dataset": {"name": ref["name"], "traj": ref["traj"], "t": int(ref["t"]),
                                  **({"replay": True} if ref.get("replay") else {})}}
        start[2] = A.wrap_angle(start[2])
        if "world" in source:
            from server.engine import get_map
            w = source["world"]
            get_map(w["family"], int(w["seed"]))
        if waypoints is not None:
            unit = path_unit(settings)
            steps, _ = self.path_steps(start, waypoints, speed, settings)
            if len(steps) == 0:
                raise ExplorerError(422, f"The drawn path is shorter than one step ({self.engine.spacing * speed:.2f} m"
                                   f"{' x ' + str(unit) + ' (time skip x block)' if unit > 1 else ''}): add "
                                   "waypoints further away.")
        else:
            steps = np.asarray(actions, np.float64).reshape(-1, 3)
            if len(steps) % time_skip:
                raise ExplorerError(422, f"time skip {time_skip} must divide the number of actions ({len(steps)}).")
            if (len(steps) // time_skip) % block:
                raise ExplorerError(422, f"block {block} must divide the number of predictions "
                                   f"({len(steps) // time_skip}).")
        if len(steps) // time_skip > self.settings.max_rollout_steps:
            raise ExplorerError(422, f"{len(steps) // time_skip} predictions is more than this server allows "
                               f"({self.settings.max_rollout_steps}); shorten the path.")
        seed = settings.get("seed")
        return RolloutSpec(model=self.model_name(), source=source, start=[float(v) for v in start],
                           steps=np.round(steps, 9).tolist(), sampler=settings.get("sampler", DEFAULT_SAMPLER_KIND),
                           sampler_steps=int(settings.get("steps", DEFAULT_SAMPLER_STEPS)),
                           timestep_spacing=settings.get("timestep_spacing"), time_skip=time_skip,
                           block=block, feedback=settings.get("feedback", "latent"), samples=samples,
                           seed=int(seed) if seed is not None else fresh_seed())

    @staticmethod
    def dataset_call(fn, *args, **kwargs):
        """Call a DatasetHost method (the viser scene's way, until it calls the host itself)."""
        return fn(*args, **kwargs)

    def dataset_replay_spec(self, ref: dict, n_steps: int, settings: dict, model: str | None = None) -> RolloutSpec:
        """Replay the recorded motion of a dataset trajectory from frame ``t``: the recorded per-frame
        relative poses become the actions; the truth is the recorded frames. ``n_steps`` predictions are cut
        to whole hops of the settings' block (at least one)."""
        ts, block = int(settings.get("time_skip", 1)), int(settings.get("block", 1))
        n_steps = max(n_steps // block, 1) * block
        steps = self.engine.datasets.recorded_steps(ref, n_steps * ts, self.engine.image_size)
        spec = self.spec_from(source={"dataset": {**ref, "replay": True}}, start=[0.0, 0.0, 0.0],
                              actions=steps.tolist(), settings=settings)
        if model:
            spec.model = model
        return spec

    def estimate(self, spec: RolloutSpec) -> float:
        return self.engine.cost_s(len(spec.steps) // spec.time_skip, spec.sampler_steps, spec.samples, spec.block)

    def path_cost(self, ws: Workspace, preview: dict | None = None) -> tuple[int, float]:
        """(predictions, estimated seconds) of rolling the workspace's drawn path (``preview``, when already
        made) out with its settings."""
        s = ws.settings
        n = max(len((preview or self.path_preview(ws))["steps"]) // int(s.get("time_skip", 1)), 1)
        return n, self.engine.cost_s(n, int(s.get("steps", DEFAULT_SAMPLER_STEPS)), int(s.get("samples", 1)),
                                     int(s.get("block", 1)))

    def submit_rollout(self, spec: RolloutSpec, *, seeded: bool, owner: Optional[str] = None,
                       on_frame=None, on_done=None) -> Job:
        """Queue a rollout. Only seeded requests are cached (an unseeded one got a fresh seed)."""
        if not self.ready:
            raise ExplorerError(503, "The model is still loading; try again in a few seconds.")

        def fn(ctx):
            if on_frame is not None:
                orig = ctx.progress

                def progress(done, total, message="", **data):
                    orig(done, total, message, **data)
                    on_frame(int(data.get("step", done - 1)))
                ctx.progress = progress
            return self.engine.rollout(ctx, spec)
        return self.queue.submit("rollout", fn, owner=owner, cache_key=("rollout:" + spec.key()) if seeded else None,
                                 estimate_s=self.estimate(spec), on_done=on_done)

    def result_of(self, job: Job):
        result = job.result
        if result is not None and hasattr(result, "id"):
            self.engine.results.put(result.id, result)   # a cache hit re-registers an evicted result
        return result

    # ------------------------------------------------------------------ workspaces
    def ws(self, wid: str) -> Workspace:
        try:
            return self.workspaces.get(wid)
        except ValueError as e:
            raise ExplorerError(400, str(e)) from None

    def set_world(self, ws: Workspace, family: str, seed: int) -> None:
        from server.engine import get_map
        get_map(family, int(seed))
        with ws.lock:
            ws.family, ws.seed = family, int(seed)
            ws.waypoints, ws.rollout_id, ws.rank_id, ws.plan_id, ws.drive, ws.goal = [], None, None, None, None, None
            ws.forbidden, ws.circles, ws.use_upload, ws.dataset = [], [], False, None
            self._place_start(ws, seed=0)
        ws.emit("world", family=family, seed=int(seed))

    # ------------------------------------------------------------------ dataset starts and replays
    def set_dataset_start(self, ws: Workspace, name: str, traj: str, t: int) -> dict:
        """Start from frame ``t`` of a dataset trajectory: its recorded frames are the context, its pose the
        start; a dataset that carries its map also switches the workspace to that map (the truth is then
        the oracle's render), otherwise the truth is the nearest recorded frame."""
        dh = self.engine.datasets
        ref = {"name": name, "traj": traj, "t": int(t)}
        pose = dh.start_pose(ref, self.engine.image_size)
        world = dh.world_of(ref)
        with ws.lock:
            if world is not None and world.family in ("rooms", "yard", "maze") and 0 <= int(world.seed) < 2_000_000:
                ws.family, ws.seed = world.family, int(world.seed)
            ws.waypoints, ws.rollout_id, ws.rank_id, ws.plan_id, ws.drive, ws.goal = [], None, None, None, None, None
            ws.forbidden, ws.circles, ws.use_upload = [], [], False
            ws.dataset = ref
            ws.start = np.asarray(pose, np.float64)
        ws.emit("world", family=ws.family, seed=int(ws.seed), dataset=ref)
        return ref

    def clear_dataset(self, ws: Workspace) -> None:
        with ws.lock:
            if ws.dataset is None:
                return
            ws.dataset, ws.waypoints, ws.rollout_id, ws.drive = None, [], None, None
            self._place_start(ws, seed=0)
        ws.emit("world", family=ws.family, seed=int(ws.seed))

    def workspace_replay(self, ws: Workspace, n_steps: int) -> Job:
        """Replay the recorded motion of the workspace's dataset trajectory from its start frame."""
        with ws.lock:
            if not ws.dataset:
                raise ExplorerError(409, "Pick a dataset start frame first (a dataset, a trajectory and a frame).")
            ref, settings = dict(ws.dataset), dict(ws.settings)
        spec = self.dataset_replay_spec(ref, n_steps, settings)
        with ws.lock:
            ws.waypoints = [list(map(float, p[:2])) for p in paths.steps_to_poses(spec.start, spec.steps)]
        ws.emit("waypoints", reason="replay", count=len(ws.waypoints))
        return self._run_for_workspace(ws, spec, seeded=settings.get("seed") is not None)

    def random_start(self, ws: Workspace) -> None:
        with ws.lock:
            ws.dataset = None      # a map pose now, not a dataset frame
            self._place_start(ws, seed=secrets.randbelow(1 << 30))
        ws.emit("start", start=ws.start.tolist())

    def set_start(self, ws: Workspace, pose) -> None:
        pose = np.asarray(pose, np.float64)
        pose[2] = A.wrap_angle(pose[2])
        with ws.lock:
            ws.start = pose
            ws.dataset = None      # a map pose now, not a dataset frame
        ws.emit("start", start=pose.tolist())

    def add_waypoint(self, ws: Workspace, xy) -> None:
        from server.schemas import MAX_WAYPOINTS
        with ws.lock:
            if len(ws.waypoints) >= MAX_WAYPOINTS:
                raise ExplorerError(422, f"at most {MAX_WAYPOINTS} waypoints")
            ws.waypoints.append([float(xy[0]), float(xy[1])])
        ws.emit("waypoints", reason="add", count=len(ws.waypoints))

    def set_forbidden(self, ws: Workspace, rects, circles) -> None:
        """Replace the workspace's forbidden rectangles [xmin, ymin, xmax, ymax] and circles [cx, cy, r]."""
        with ws.lock:
            ws.forbidden, ws.circles = [list(map(float, r)) for r in rects], [list(map(float, c)) for c in circles]
        ws.emit("forbidden", zones=ws.forbidden, circles=ws.circles)

    def add_forbidden(self, ws: Workspace, rect=None, circle=None) -> None:
        """Add one forbidden rectangle [xmin, ymin, xmax, ymax] or circle [cx, cy, r] (what the scene draws
        with two clicks), held to the bounds the API's schemas put on them."""
        from pydantic import ValidationError
        from server.schemas import MAX_ZONES, Circle, Rect
        shape = [float(v) for v in (rect if rect is not None else circle)]
        schema, fields = ((Rect, ("xmin", "ymin", "xmax", "ymax")) if rect is not None
                          else (Circle, ("x", "y", "radius")))
        try:
            schema(**dict(zip(fields, shape)))
        except ValidationError as e:
            raise ExplorerError(422, f"not a forbidden {'zone' if rect is not None else 'circle'}: "
                               f"{e.errors()[0]['msg']}") from None
        with ws.lock:
            shapes = ws.forbidden if rect is not None else ws.circles
            if len(shapes) >= MAX_ZONES:
                raise ExplorerError(422, f"at most {MAX_ZONES} forbidden {'zones' if rect is not None else 'circles'}")
            shapes.append(shape)
        ws.emit("forbidden", zones=ws.forbidden, circles=ws.circles)

    def move_waypoint(self, ws: Workspace, i: int, xy) -> None:
        with ws.lock:
            if not 0 <= i < len(ws.waypoints):
                raise ExplorerError(404, f"no waypoint #{i} (there are {len(ws.waypoints)})")
            ws.waypoints[i] = [float(xy[0]), float(xy[1])]
        ws.emit("waypoints", reason="move", index=i, count=len(ws.waypoints))

    def delete_waypoint(self, ws: Workspace, i: int | None = None) -> None:
        with ws.lock:
            if not ws.waypoints:
                raise ExplorerError(404, "there are no waypoints to delete")
            i = len(ws.waypoints) - 1 if i is None else i
            if not 0 <= i < len(ws.waypoints):
                raise ExplorerError(404, f"no waypoint #{i} (there are {len(ws.waypoints)})")
            ws.waypoints.pop(i)
        ws.emit("waypoints", reason="delete", index=i, count=len(ws.waypoints))

    def set_waypoints(self, ws: Workspace, waypoints) -> None:
        with ws.lock:
            ws.waypoints = [[float(x), float(y)] for x, y in waypoints]
        ws.emit("waypoints", reason="set", count=len(ws.waypoints))

    def update_settings(self, ws: Workspace, **changes) -> None:
        with ws.lock:
            changed = {k: v for k, v in changes.items() if ws.settings.get(k) != v}
            ws.settings.update(changed)
        if changed:
            ws.emit("settings", settings=dict(ws.settings))

    def set_frame(self, ws: Workspace, frame: int) -> None:
        with ws.lock:
            result = self.engine.results.get(ws.rollout_id) if ws.rollout_id else None
            n = result.n_pred if result is not None else 0
            frame = int(max(0, min(frame, max(n - 1, 0))))
            if frame == ws.frame:
                return
            ws.frame = frame
        ws.emit("frame", frame=frame)

    def path_steps(self, start, waypoints, speed: float, settings: dict):
        """A drawn path -> (metric per-step relative poses (T, 3), world poses (T, 3)) at the world's step
        length x ``speed``: at most the server's prediction cap, cut to whole hops of ``settings``."""
        return paths.polyline_to_steps(start, waypoints, self.engine.spacing, speed,
                                       self.settings.max_rollout_steps * int(settings.get("time_skip", 1)),
                                       multiple_of=path_unit(settings))

    def path_preview(self, ws: Workspace) -> dict:
        with ws.lock:
            if not ws.waypoints:
                return {"steps": [], "poses": [], "actions": []}
            steps, poses = self.path_steps(ws.start, ws.waypoints, ws.speed, ws.settings)
            zones, circles = [list(z) for z in ws.forbidden], [list(c) for c in ws.circles]
        return {"steps": steps.tolist(), "poses": poses.tolist(),
                "actions": paths.model_actions(steps, self.engine.spacing).tolist() if len(steps) else [],
                "violations": paths.zone_violations(steps, poses, zones, circles)}

    def workspace_rollout(self, ws: Workspace) -> Job:
        with ws.lock:
            if not ws.waypoints:
                raise ExplorerError(422, "Draw a path first: click at least one waypoint on the ground.")
            settings = dict(ws.settings)
            spec = self.spec_from(source=ws.source, start=ws.start.copy(), waypoints=list(ws.waypoints),
                                  speed=ws.speed, settings=settings)
        return self._run_for_workspace(ws, spec, seeded=settings.get("seed") is not None)

    def _run_for_workspace(self, ws: Workspace, spec: RolloutSpec, seeded: bool, frame: int = 0) -> Job:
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

        def on_frame(i: int):
            ws.emit("rollout_frame", step=i, n=n_pred)
        job = self.submit_rollout(spec, seeded=seeded, owner=ws.id, on_frame=on_frame, on_done=on_done)
        with ws.lock:
            if not job.done:
                ws.job_id = job.id
        return job

    # ------------------------------------------------------------------ live drive
    def drive_reset(self, ws: Workspace, wait_s: float = 60.0) -> dict:
        source, start = ws.source, ws.start.copy()

        def fn(ctx):
            state = self.engine.drive_reset(source, start)
            return state
        job = self.queue.submit("drive_reset", fn, owner=ws.id, estimate_s=0.05)
        if not job.wait(wait_s) or job.status != "done":
            raise ExplorerError(job.error_status or 422, job.error or "drive reset did not finish in time")
        with ws.lock:
            ws.drive = job.result
        ws.emit("drive", t=0, pose=start.tolist())
        return {"pose": start.tolist(), "t": 0}

    def drive_step(self, ws: Workspace, dx: float, dy: float, dyaw_deg: float, k: int,
                   wait_s: float = 60.0) -> dict:
        t0 = time.perf_counter()
        if ws.drive is None:
            self.drive_reset(ws, wait_s)
        state = ws.drive
        settings = dict(ws.settings)
        seed = settings.get("seed")
        if seed is None:
            seed = state.setdefault("seed", fresh_seed())
        delta = np.array([dx, dy, np.radians(dyaw_deg)], np.float64)

        def fn(ctx):
            return self.engine.drive_step(state, delta, k, settings.get("sampler", DEFAULT_SAMPLER_KIND),
                                          int(settings.get("steps", DEFAULT_SAMPLER_STEPS)), int(seed),
                                          settings.get("timestep_spacing"))
        job = self.queue.submit("drive", fn, owner=ws.id,
                                estimate_s=self.engine.cost_s(1, int(settings.get("steps", DEFAULT_SAMPLER_STEPS)), 1))
        if not job.wait(wait_s) or job.status != "done":
            raise ExplorerError(job.error_status or 422, job.error or "drive step did not finish in time")
        out = dict(job.result)
        out["latency_ms"] = round((time.perf_counter() - t0) * 1000, 2)
        out["seed"] = int(seed)
        state["last"] = out
        ws.emit("drive", t=out["t"], pose=out["pose"], latency_ms=out["latency_ms"], metrics=out["metrics"],
                action=out["action"], metric=out["metric"])
        return out

    # ------------------------------------------------------------------ A/B
    def known_models(self) -> set[str]:
        from server.model_host import available_models
        return {m["name"] for m in available_models()} | set(self.engine.loaded_names())

    def ab_specs(self, base: dict, a: dict, b: dict) -> tuple[RolloutSpec, RolloutSpec]:
        """Two specs on one trajectory. ``base``: source, start and waypoints/actions/replay_steps (+ speed);
        ``a``/``b``: {"model", "settings", "label"}. Without seeds both sides share one fresh seed."""
        known = self.known_models()
        seed = fresh_seed()
        specs = []
        for arm in (a, b):
            model = arm.get("model")
            if model and model not in known:
                raise ExplorerError(404, f"No model named {model!r}; available: {sorted(known)}.")
            settings = dict(arm.get("settings") or {})
            if settings.get("seed") is None:
                settings["seed"] = seed
            if base.get("replay_steps") is not None:
                spec = self.dataset_replay_spec(base["source"]["dataset"], int(base["replay_steps"]), settings)
            else:
                spec = self.spec_from(source=base["source"], start=base["start"], waypoints=base.get("waypoints"),
                                      actions=base.get("actions"), speed=base.get("speed", 1.0), settings=settings)
            if model:
                spec.model = model
            specs.append(spec)
        return specs[0], specs[1]

    def submit_ab(self, base: dict, a: dict, b: dict, owner: Optional[str] = None, on_done=None) -> Job:
        if not self.ready:
            raise ExplorerError(503, "The model is still loading; try again in a few seconds.")
        spec_a, spec_b = self.ab_specs(base, a, b)

        def fn(ctx):
            t0 = time.perf_counter()
            results = []
            for k, spec in enumerate((spec_a, spec_b)):
                orig = ctx.progress

                def progress(done, total, message="", _k=k, _orig=orig, **data):
                    _orig(_k * total + done, 2 * total, f"{'AB'[_k]}: {message}", **data)
                sub = type("Ctx", (), {"progress": staticmethod(progress), "check": staticmethod(ctx.check)})()
                results.append(self.engine.rollout(sub, spec))
            labels = [arm.get("label") or self._arm_label(r) for arm, r in zip((a, b), results)]
            out = self._ab_json(results, labels)
            out["timing"] = {"compute_ms": round((time.perf_counter() - t0) * 1000, 1)}
            self.ab_results.put(out["id"], out)
            return out
        return self.queue.submit("ab", fn, owner=owner, estimate_s=self.estimate(spec_a) + self.estimate(spec_b),
                                 on_done=on_done)

    @staticmethod
    def _arm_label(result) -> str:
        """What an A/B arm ran: the spacing as resolved, so a model-default arm reads like an explicit one."""
        spec = result.spec
        block = f" · block {spec.block}" if spec.block > 1 else ""
        return (f"{spec.model} · {spec.sampler} {spec.sampler_steps} steps ({result.timestep_spacing}) · "
                f"skip {spec.time_skip}{block}")

    @staticmethod
    def _ab_json(results, labels) -> dict:
        from server.engine import image_metrics
        ra, rb = results
        m = min(ra.n_pred, rb.n_pred)
        psnr_ab = ssim_ab = []
        if m and ra.pred.shape[2:] == rb.pred.shape[2:]:
            psnr_ab, ssim_ab = image_metrics(ra.pred[0, :m], rb.pred[0, :m])
        mean = lambda v: round(float(np.mean(v)), 3) if len(v) else None
        summary = {"mean_psnr_a": mean(ra.psnr), "mean_psnr_b": mean(rb.psnr), "mean_ssim_a": mean(ra.ssim),
                   "mean_ssim_b": mean(rb.ssim), "mean_psnr_a_vs_b": mean(psnr_ab)}
        if ra.psnr and rb.psnr:
            summary["closer_to_truth"] = "a" if np.mean(ra.psnr) > np.mean(rb.psnr) else "b"
        return {"id": "ab-" + secrets.token_hex(6),
                "a": {"label": labels[0], "model": ra.spec.model, "rollout_id": ra.id, "rollout": ra.to_json()},
                "b": {"label": labels[1], "model": rb.spec.model, "rollout_id": rb.id, "rollout": rb.to_json()},
                "curves": {"psnr_a": ra.psnr, "psnr_b": rb.psnr, "ssim_a": ra.ssim, "ssim_b": rb.ssim,
                           "psnr_a_vs_b": psnr_ab, "ssim_a_vs_b": ssim_ab},
                "truth": ra.truth_info or {"kind": "none"}, "summary": summary}

    def workspace_ab(self, ws: Workspace, a: dict, b: dict) -> Job:
        with ws.lock:
            if not ws.waypoints:
                raise ExplorerError(422, "Draw a path first: click at least one waypoint on the ground.")
            base = {"source": ws.source, "start": ws.start.copy(), "waypoints": list(ws.waypoints), "speed": ws.speed}
        ws.emit("ab_started")

        def on_done(job):
            if job.status == "done":
                ws.emit("ab_done", ab_id=job.result["id"], job_id=job.id)
            else:
                ws.emit("ab_failed", job_id=job.id, status=job.status, error=job.error)
        return self.submit_ab(base, a, b, owner=ws.id, on_done=on_done)

    # ------------------------------------------------------------------ sessions
    def session_of(self, rollout_id: str, name: str = "session", frame: int = 0,
                   ws: Optional[Workspace] = None) -> SessionDoc:
        result = self.engine.results.get(rollout_id)
        if result is None:
            raise ExplorerError(404, f"No rollout {rollout_id!r} (results are kept in memory, the most recent "
                               f"{self.settings.result_cache}); run it again.")
        spec = result.spec
        src = spec.source
        return SessionDoc(name=name, model=spec.model, world=src.get("world"), upload_id=src.get("upload_id"),
                          dataset=src.get("dataset"),
                          start={"x": spec.start[0], "y": spec.start[1], "yaw": spec.start[2]},
                          actions=[tuple(s) for s in spec.steps],
                          waypoints=[tuple(w) for w in ws.waypoints] if ws is not None and ws.waypoints else None,
                          settings={"sampler": spec.sampler, "steps": spec.sampler_steps,
                                    "timestep_spacing": result.timestep_spacing, "time_skip": spec.time_skip,
                                    "block": spec.block, "feedback": spec.feedback, "samples": spec.samples,
                                    "seed": spec.seed},
                          frame=min(frame, result.n_pred - 1), created=time.time(),
                          frames_sha256=result.frames_digest())

    def spec_of_session(self, doc: SessionDoc) -> RolloutSpec:
        if doc.model != self.model_name():
            raise ExplorerError(409, f"session was made with model {doc.model!r} but this server hosts "
                               f"{self.model_name()!r}; select that model first (POST /api/models/select).")
        source = ({"world": doc.world.model_dump()} if doc.world else
                  {"dataset": doc.dataset.model_dump()} if doc.dataset else {"upload_id": doc.upload_id})
        return self.spec_from(source=source, start=doc.start.as_list(), actions=[list(a) for a in doc.actions],
                              settings=doc.settings.model_dump())

    def open_session(self, ws: Workspace, doc: SessionDoc) -> Job:
        spec = self.spec_of_session(doc)
        with ws.lock:
            if doc.world:
                ws.family, ws.seed, ws.use_upload, ws.dataset = doc.world.family, doc.world.seed, False, None
            elif doc.dataset:
                ws.use_upload = False
                ws.dataset = {k: v for k, v in doc.dataset.model_dump().items() if k != "replay"}
                world = self.engine.datasets.world_of(ws.dataset)
                if world is not None and world.family in ("rooms", "yard", "maze"):
                    ws.family, ws.seed = world.family, int(world.seed)
            else:
                ws.upload_id, ws.use_upload = doc.upload_id, True
            ws.start = np.asarray(spec.start, np.float64)
            ws.waypoints = [list(w) for w in doc.waypoints] if doc.waypoints else \
                [list(p[:2]) for p in paths.steps_to_poses(spec.start, spec.steps)]
            ws.speed = doc.speed
            ws.settings.update(doc.settings.model_dump())
        ws.emit("world", family=ws.family, seed=ws.seed)
        return self._run_for_workspace(ws, spec, seeded=True, frame=doc.frame)
