"""Planning in the explorer (docs/explorer.md, What a person can do, items 5-7) on top of ``nwm.planning``: rank policy samples toward
a goal (a fan coloured by energy, the best highlighted, click one to roll it out), plan with CEM (each
iteration's population and elites, the energy curve), constraints (forbidden zones drawn on the map,
action-rule presets). Either planner rolls out with the learned model or, on request, its oracle
(``nwm.planning.oracle``: the true views of the request's map), so a person sees where the two plans part.
Importing this module fails cleanly when ``nwm.planning`` is absent.
"""
from __future__ import annotations

import math
import secrets
import threading
import time
from dataclasses import dataclass
from typing import Callable, Optional

import numpy as np

from nwm.data import actions as A
from nwm.data import transforms as T
from nwm.planning import (CEMConfig, Energy, ForwardFirst, LeftRightFirst, MaxSpeed, MaxTurnRate, NoLeftTurns,
                          StraightThenForward, forbidden_zones, plan_cem, rank_policy_samples)
from nwm.planning.oracle import OracleWorldModel
from nwm.planning.problem import energy_colours
from server import responses as R
from server.cache import BoundedCache
from server.sources import get_map, render_truth, truth_render_settings
from server.errors import ExplorerError
from server.explorer import PathSpec, fresh_seed
from server.explorer.edits import validated
from server.jobs import Job
from server.schemas import (Circle, PlanningSettings, PlanningWorldModel, PlanRequest, Pose, RankRequest, Rect,
                            SamplerSettings, WorldRef, WorldSource)
from server.workspace import Workspace

PRESETS = {
    "forward_first": ("Forward first, then sideways (Table 3)", lambda: [ForwardFirst()]),
    "left_right_first": ("Left-right first (Table 3)", lambda: [LeftRightFirst()]),
    "straight_then_forward": ("Straight, then forward (Table 3)", lambda: [StraightThenForward()]),
    "no_left_turns": ("No left turns", lambda: [NoLeftTurns()]),
    "speed_limit": ("Speed limit 0.2 m/step", lambda: [MaxSpeed(0.2)]),
    "turn_limit": ("Turn limit 0.2 rad/step", lambda: [MaxTurnRate(0.2)]),
}
MAX_RESULTS = 32
# Planning imagines the goal frame in one prediction: on the validation world the energies ranked NoMaD's samples
# better so than through 8 imagined frames (docs/planning-validation.md, Which similarity), at an eighth of the cost.
PLANNING_TIME_SKIP = 8


@dataclass
class PlanningResult:
    """A ranking or a plan: the request it answered, the settings it ran with (seed and spacing resolved),
    each candidate's steps (and the plan's), and the JSON the API answers."""
    request: RankRequest
    settings: PlanningSettings
    candidate_steps: list[np.ndarray]
    plan_steps: Optional[np.ndarray]
    out: R.PlanningOut

    def to_json(self) -> dict:
        """The result as the API sends it: without the fields of the other kind (a ranking has no plan)."""
        return self.out.model_dump(mode="json", exclude_unset=True)


@dataclass
class _Problem:
    """What a ranking or a plan scores candidates with: ``wm`` rolls them out (the learned model or its
    oracle); the latents, the energy and the sampler are the learned model's either way."""
    wm: object
    latents: object
    context: object
    goal_image: object
    energy: Energy
    sampler: object
    start: np.ndarray
    settings: PlanningSettings


class PlanningHost:
    def __init__(self, explorer):
        self.explorer = explorer
        self._policy_source = None
        self.results: BoundedCache[str, PlanningResult] = BoundedCache(MAX_RESULTS)
        self._lock = threading.Lock()

    # ------------------------------------------------------------------ data
    @staticmethod
    def presets() -> list[dict]:
        return [{"name": k, "label": v[0], "constraints": [c.to_dict() for c in v[1]()]} for k, v in PRESETS.items()]

    @staticmethod
    def constraints(preset, forbidden, circles=()) -> list:
        out = []
        if preset:
            if preset not in PRESETS:
                raise ExplorerError(422, f"unknown constraint preset {preset!r}; choose one of {sorted(PRESETS)}")
            out += PRESETS[preset][1]()
        return out + forbidden_zones(forbidden, circles)

    def get(self, pid: str) -> Optional[PlanningResult]:
        return self.results.get(pid)

    # ------------------------------------------------------------------ jobs
    def submit(self, kind: str, body: RankRequest, ws: Optional[Workspace] = None,
               on_done: Optional[Callable[[Job], None]] = None) -> Job:
        """Queue a ranking (``rank``, a RankRequest) or a CEM plan (``plan``, a PlanRequest)."""
        ex = self.explorer
        ex.check_ready()
        forbidden = [[r.xmin, r.ymin, r.xmax, r.ymax] for r in body.forbidden]
        circles = [[c.x, c.y, c.radius] for c in body.forbidden_circles]
        constraints = self.constraints(body.preset, forbidden, circles)
        source = self.policy_source() if kind == "rank" or body.first == "policy" or \
            getattr(body, "parameterisation", None) == "policy_noise" else None
        if source is not None and body.horizon > source.horizon:
            if kind == "plan":
                raise ExplorerError(422, f"CEM starts from the policy's samples ({source.name}: {source.horizon} "
                                         f"steps); ask for a horizon of at most that (got {body.horizon}), or for "
                                         "first: gaussian.")
            raise ExplorerError(422, f"The policy ({source.name}) proposes {source.horizon} steps; ask for a horizon "
                                     f"of at most that (got {body.horizon}), or plan with CEM.")
        ran = body.settings.model_copy(update={"seed": body.settings.seed if body.settings.seed is not None
                                               else fresh_seed()})
        asked = R.PlanningAsked(kind=kind, world=body.world.model_dump(), start=body.start.as_list(), goal=body.goal.as_list(),
                                seed=ran.seed, preset=body.preset, forbidden=forbidden, forbidden_circles=circles,
                                n=body.n, horizon=body.horizon, world_model=body.world_model,
                                look_around=body.look_around)
        if source is not None:
            asked.policy = R.PlanningPolicy(name=source.name, uses_goal=source.uses_goal, fallback=source.fallback)

        def fn(ctx):
            t0 = time.perf_counter()
            wm = ex.engine.wm
            start = np.array(body.start.as_list(), np.float64)
            context = T.images_to_tensor(ex.engine.context_images(ex.engine.frames_of(WorldSource(
                family=body.world.family, seed=body.world.seed)), start))
            goal_img = T.to_tensor(render_truth(body.world.family, body.world.seed, np.array([body.goal.as_list()]),
                                                ex.engine.image_size)[0])
            problem = _Problem(wm=self._roller(body, wm, start), latents=wm.encode(context), context=context,
                               goal_image=goal_img,
                               energy=Energy(wm, goal_image=goal_img, constraints=constraints,  # default similarity
                                             look_around=body.look_around),
                               sampler=wm.sampler(ran.sampler, ran.steps, timestep_spacing=ran.timestep_spacing),
                               start=start, settings=ran)
            ran.timestep_spacing = problem.sampler.timestep_spacing  # as resolved by the model that ran
            asked.settings = PlanningSettings(**ran.model_dump())   # every field set: the results show them all
            if kind == "rank":
                record = self._rank(ctx, problem, body, source, asked)
            else:
                record = self._plan(ctx, problem, body, source, ws, asked)
            record.out.timing = R.JobTiming(compute_ms=round((time.perf_counter() - t0) * 1000, 1))
            if body.world_model == "oracle":
                record.out.message += " (rolled out by the oracle: the true views)"
            self.results.put(record.out.id, record)
            return record.to_json()
        # The learned model's cost for the oracle too: an upper bound (it renders and encodes instead of
        # sampling), kept because the renderer's speed is not measured at start-up as the model's is.
        predictions = body.horizon // ran.time_skip  # a candidate's imagined frames (the request checks it divides)
        # a rollout per look, the best plan decoded
        estimate = ex.engine.cost_s(predictions, ran.steps, body.n, decoded=predictions) * len(body.look_around)
        if kind != "rank":
            estimate *= body.iterations * body.repeats
        return ex.queue.submit(kind, fn, owner=ws.id if ws else None, estimate_s=estimate, on_done=on_done)

    @staticmethod
    def _roller(body: RankRequest, wm, start: np.ndarray):
        """What rolls the candidates out: the learned model, or the oracle of the request's map from its start
        pose, drawn with the map and render settings of the server's truth frames."""
        if body.world_model == "model":
            return wm
        return OracleWorldModel(wm, get_map(body.world.family, body.world.seed), start,
                                render_settings=truth_render_settings())

    @staticmethod
    def _policy(problem: _Problem, source, horizon: int):
        """The policy toward the problem's goal, ``policy(n, generator)``: its paths cut to ``horizon`` steps."""
        policy = source(problem.context[None], problem.goal_image[None])
        if horizon < source.horizon:  # a prefix of each proposed path
            policy = lambda n, generator, full=policy: full(n, generator)[:, :horizon]
        return policy

    def _rank(self, ctx, problem: _Problem, body: RankRequest, source, asked: R.PlanningAsked) -> PlanningResult:
        horizon = body.horizon
        policy = self._policy(problem, source, horizon)
        res = rank_policy_samples(problem.wm, problem.latents, policy, problem.energy, n=body.n,
                                  start_pose=tuple(problem.start), sampler=problem.sampler, seed=problem.settings.seed,
                                  time_skip=problem.settings.time_skip, feedback=problem.settings.feedback,
                                  on_progress=lambda stage, d, t: ctx.progress(
                                      {"sample": 0, "rollout": d, "score": horizon}[stage], horizon + 1, stage))
        steps = [np.round(res.steps[i].numpy(), 6) for i in range(len(res.energies))]
        return PlanningResult(request=body, settings=problem.settings, candidate_steps=steps, plan_steps=None,
                              out=self._rank_out(res, asked, steps))

    def _plan(self, ctx, problem: _Problem, body: PlanRequest, source, ws: Optional[Workspace],
              asked: R.PlanningAsked) -> PlanningResult:
        s = problem.settings
        cfg = CEMConfig(horizon=body.horizon, n_candidates=body.n, topk=min(body.topk, body.n),
                        iterations=body.iterations, repeats=body.repeats, time_skip=s.time_skip, feedback=s.feedback,
                        parameterisation=body.parameterisation, first=body.first)
        # whole: CEM cuts the policy's paths to its horizon itself, and searches its latent space (policy_noise)
        policy = None if source is None else source(problem.context[None], problem.goal_image[None])

        def on_iteration(it):
            ctx.check()
            if ws is not None:
                ws.emit("plan_progress", iteration=it.index, best=it.best_energy,
                        population=np.round(it.world_poses.numpy(), 4).tolist(), elites=it.elites.tolist())
        res = plan_cem(problem.wm, problem.latents, problem.energy, cfg, start_pose=tuple(problem.start),
                       sampler=problem.sampler, seed=s.seed, on_iteration=on_iteration, policy=policy,
                       on_step=lambda it, i, total: ctx.progress(it * total + i, body.iterations * total + 1,
                                                                f"iteration {it + 1}"))
        last = res.iterations[-1]
        steps = [np.round(last.steps[i].numpy(), 6) for i in range(len(last.energies))]
        plan_steps = np.round(res.steps.numpy(), 6)
        return PlanningResult(request=body, settings=s, candidate_steps=steps, plan_steps=plan_steps,
                              out=self._plan_out(res, asked, steps, plan_steps))

    def policy_source(self):
        """The one policy source of every planner (nwm.planning.policy.load_policy): the shipped NoMaD,
        else the goal-blind fallback; loaded once, on first use."""
        with self._lock:
            if self._policy_source is None:
                from nwm.planning.policy import load_policy
                self._policy_source = load_policy(spacing=self.explorer.engine.spacing)
            return self._policy_source

    @staticmethod
    def _energy(e) -> float | None:
        e = float(e)
        return e if math.isfinite(e) else None

    @staticmethod
    def _against_the_truth(cands: list[dict], goal) -> float | None:
        """Give each candidate its final position's distance to the goal pose (the truth a map knows) and
        return the pool's Spearman correlation of energy with that distance (1: the energy ranks as the truth
        does; None with fewer than 3 finite energies)."""
        from nwm.planning.navigation_rows import spearman
        for c in cands:
            c["goal_error_m"] = round(float(np.hypot(*(np.asarray(c["poses"][-1][:2]) - np.asarray(goal[:2])))), 4)
        finite = [c for c in cands if c["energy"] is not None]
        if len(finite) < 3:
            return None
        return round(spearman([c["energy"] for c in finite], [c["goal_error_m"] for c in finite]), 4)

    def _rank_out(self, res, asked: R.PlanningAsked, steps: list[np.ndarray]) -> R.PlanningOut:
        cands = []
        colours = energy_colours(res.energies.tolist(), res.feasible.tolist())
        for i in range(len(res.energies)):
            cands.append({"index": i, "energy": self._energy(res.energies[i]), "feasible": bool(res.feasible[i]),
                          "colour": colours[i], "violations": int(res.violations[i]), "rank": int(res.ranks[i]),
                          "poses": np.round(res.world_poses[i].numpy(), 5).tolist(), "steps": steps[i].tolist()})
        note = f"policy: {asked.policy.name}"
        if asked.policy.fallback:
            note += " (no NoMaD checkpoint is shipped: the samples never see the goal)"
        spearman = self._against_the_truth(cands, asked.goal)
        return R.PlanningOut(**asked.model_dump(exclude_unset=True), id="p-" + secrets.token_hex(6),
                             candidates=cands, best=int(res.best), energy_truth_spearman=spearman,
                             order=res.order.tolist(), all_rejected=bool(res.all_rejected),
                             message=res.message or f"{len(cands)} samples ranked; best #{res.best}", note=note)

    def _plan_out(self, res, asked: R.PlanningAsked, steps: list[np.ndarray], plan_steps: np.ndarray) -> R.PlanningOut:
        iters = []
        for it in res.iterations:
            iters.append({"index": it.index, "best_energy": self._energy(it.best_energy),
                          "energies": [self._energy(e) for e in it.energies], "elites": it.elites.tolist(),
                          "feasible": it.feasible.tolist(),
                          "poses": np.round(it.world_poses.numpy(), 4).tolist()})
        last = res.iterations[-1]
        colours = energy_colours(last.energies.tolist(), last.feasible.tolist())
        cands = [{"index": i, "energy": self._energy(last.energies[i]), "feasible": bool(last.feasible[i]),
                  "colour": colours[i], "violations": int(last.violations[i]), "poses": np.round(last.world_poses[i].numpy(), 5).tolist(),
                  "steps": steps[i].tolist()} for i in range(len(last.energies))]
        plan = {"energy": self._energy(res.energy), "feasible": bool(res.feasible), "source": res.source,
                "poses": np.round(res.world_poses.numpy(), 5).tolist(), "steps": plan_steps.tolist()}
        spearman = self._against_the_truth(cands, asked.goal)
        return R.PlanningOut(**asked.model_dump(exclude_unset=True), id="p-" + secrets.token_hex(6),
                             iterations=iters, candidates=cands, energy_truth_spearman=spearman,
                             best=int(last.elites[0]), plan=plan,
                             energy_curve=[self._energy(e) for e in res.energy_curve],
                             message=res.message or f"CEM: {len(iters)} iteration(s) x {len(cands)}; plan energy "
                                                    f"{res.energy:.4f} ({res.source})")

    # ------------------------------------------------------------------ workspace glue
    def workspace_run(self, ws: Workspace, kind: str, n: int = 16, preset: Optional[str] = None,
                      horizon: int = 8, world_model: PlanningWorldModel = "model",
                      time_skip: Optional[int] = None) -> Job:
        """Rank (``rank``) or plan (``plan``) from the workspace's start toward its goal, with its settings,
        forbidden zones and preset, rolling out with ``world_model``; ``time_skip`` None: ``PLANNING_TIME_SKIP``
        where it divides the horizon, else the workspace's."""
        ex = self.explorer
        if ws.goal is None:
            raise ExplorerError(422, "Set a goal first (Click adds: goal, or 'Goal = end of path').")
        if ws.use_upload:
            raise ExplorerError(422, "Planning needs a map (the goal's view is rendered from it), not an uploaded "
                                     "image.")
        if ws.dataset is not None and ex.engine.datasets.world_of(ws.dataset) is None:
            raise ExplorerError(422, "Planning needs a map (the goal's view is rendered from it); this workspace "
                                     "starts from a frame of a dataset without one. Choose a world start to plan.")
        pose = lambda p: Pose(x=p[0], y=p[1], yaw=float(A.wrap_angle(p[2])))
        with ws.lock:
            settings = ws.settings.model_dump(include=set(PlanningSettings.model_fields))
            settings["time_skip"] = time_skip or (PLANNING_TIME_SKIP if horizon % PLANNING_TIME_SKIP == 0
                                                  else ws.settings.time_skip)
            fields = dict(world=WorldRef(family=ws.family, seed=ws.seed), start=pose(ws.start), goal=pose(ws.goal),
                          n=n if kind == "rank" else max(n, 2), horizon=horizon, settings=PlanningSettings(**settings),
                          forbidden=[Rect(xmin=r[0], ymin=r[1], xmax=r[2], ymax=r[3]) for r in ws.forbidden],
                          forbidden_circles=[Circle(x=c[0], y=c[1], radius=c[2]) for c in ws.circles],
                          preset=preset if preset is not None else ws.preset, world_model=world_model)
        # e.g. a horizon that is not a multiple of the workspace's time skip is refused here
        body = validated(RankRequest if kind == "rank" else PlanRequest, **fields)
        ws.emit("plan_started", kind=kind)

        def on_done(job):
            if job.status == "done":
                ex.set_planning_result(ws, kind, job.result["id"])
            else:
                ws.emit("plan_failed", status=job.status, error=job.error)
        return self.submit(kind, body, ws, on_done)

    def _candidate(self, ws: Workspace, index: int,
                   plan_id: Optional[str] = None) -> tuple[PlanningResult, np.ndarray]:
        """(the result, the per-step actions) of candidate ``index`` (-1: the CEM plan) of ``plan_id``, one of
        the workspace's latest ranking and plan (without it: the ranking, else the plan)."""
        if plan_id is not None and plan_id not in (ws.rank_id, ws.plan_id):
            raise ExplorerError(404, f"{plan_id} is not this workspace's latest ranking or plan; rank or plan again.")
        pid = plan_id or ws.rank_id or ws.plan_id
        record = self.get(pid) if pid else None
        if record is None:
            raise ExplorerError(404, "Rank samples or plan first.")
        if index == -1 and record.plan_steps is not None:
            return record, record.plan_steps
        if not 0 <= index < len(record.candidate_steps):
            raise ExplorerError(404, f"no candidate #{index} (there are {len(record.candidate_steps)})")
        return record, record.candidate_steps[index]

    def rollout_candidate(self, ws: Workspace, index: int, plan_id: Optional[str] = None) -> Job:
        """Roll candidate ``index`` (-1: the CEM plan) out, one frame per step, with the settings it was scored
        with. The drawn path stays as it is (``candidate_as_path`` makes the candidate the drawn path)."""
        record, steps = self._candidate(ws, index, plan_id)
        ex, body = self.explorer, record.request
        path = PathSpec(source=WorldSource(family=body.world.family, seed=body.world.seed),
                        start=body.start.as_list(), actions=steps.tolist())
        spec = ex.spec_from(path, SamplerSettings(**record.settings.model_dump() | {"time_skip": 1}))
        return ex.run_for_workspace(ws, spec, seeded=True)

    def candidate_as_path(self, ws: Workspace, index: int, plan_id: Optional[str] = None) -> None:
        """Make candidate ``index`` the drawn path: its poses become the waypoints, from the start it was
        planned from."""
        record, steps = self._candidate(ws, index, plan_id)
        start = np.asarray(record.request.start.as_list(), np.float64)
        if not np.allclose(start, ws.start):
            self.explorer.set_start(ws, start)
        self.explorer.show_path(ws, A.integrate(start, steps)[:, :2], "candidate")

    def select_candidate(self, ws: Workspace, index: int, plan_id: str) -> None:
        """Tell the workspace's views which candidate the page's ranking table selected (the scene rings it)."""
        self._candidate(ws, index, plan_id)
        ws.emit("candidate_selected", plan_id=plan_id, index=index)
