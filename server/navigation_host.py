"""Closed-loop navigation in the explorer (docs/explorer.md, What a person can do, item 10) on top of
``nwm.planning.navigate``: from the workspace's start to its goal anywhere reachable on its map, a route of goal
images, then plan, execute in the world (walls stop the robot), observe and plan again, in the model's worker.
Each plan step reaches the page and the scene as a workspace event (``navigate_step``: where it stood, what it
planned and imagined, what it executed and saw, whether it bumped a wall); the episode ends in ``navigate_done``.
"""
from __future__ import annotations

import base64
import secrets
from typing import Optional

import numpy as np

from nwm.data.transforms import tensor_to_images
from nwm.planning.navigate import NavigationConfig, Navigator
from nwm.planning.route import Unreachable, make_route
from server.cache import BoundedCache
from server.engine import png_bytes
from server.errors import ExplorerError
from server.jobs import Job
from server.schemas import NavigateRequest
from server.sources import get_map
from server.workspace import Workspace

MAX_NAVIGATIONS = 8
NAVIGATION_TIMEOUT_S = 900.0   # an episode of a far goal plans tens of times


def data_url(image: Optional[np.ndarray]) -> Optional[str]:
    return None if image is None else "data:image/png;base64," + base64.b64encode(png_bytes(image)).decode()


class NavigationHost:
    def __init__(self, explorer):
        self.explorer = explorer
        self.results: BoundedCache[str, dict] = BoundedCache(MAX_NAVIGATIONS)

    def get(self, nav_id: str) -> dict:
        record = self.results.get(nav_id)
        if record is None:
            raise ExplorerError(404, f"No navigation {nav_id!r} (only the last {MAX_NAVIGATIONS} are kept).")
        return record

    def _problem(self, ws: Workspace, config: NavigationConfig):
        """The workspace's map, start, goal and route; a 422 in words where there is none."""
        if ws.goal is None:
            raise ExplorerError(422, "Set a goal first (minimap tool 'set goal', or Click adds: goal in the scene).")
        if ws.use_upload or ws.dataset is not None:
            raise ExplorerError(422, "Navigation drives in a world with a map; this workspace starts from an "
                                     "uploaded image or a dataset frame. Choose a world start to navigate.")
        with ws.lock:
            family, seed, start, goal = ws.family, ws.seed, ws.start.copy(), ws.goal.copy()
        world_map = get_map(family, seed)
        try:
            route = make_route(world_map, start, goal, config.route_spacing)
        except Unreachable as e:
            raise ExplorerError(422, f"Cannot navigate there: {e}. Put the start and the goal in free space "
                                     "that a path joins.") from None
        return world_map, start, goal, route

    def submit(self, ws: Workspace, body: NavigateRequest) -> Job:
        ex = self.explorer
        ex.check_ready()
        config = NavigationConfig(route_spacing=body.route_spacing, execute=body.execute, n_samples=body.n)
        world_map, start, goal, route = self._problem(ws, config)
        wm, s = ex.engine.wm, ws.settings
        navigator = Navigator(wm, ex.planner.policy_source(), config,
                              sampler=wm.sampler(s.sampler, s.steps, timestep_spacing=s.timestep_spacing))
        nav_id = "n-" + secrets.token_hex(6)
        budget = config.budget(route, wm.spacing)

        def on_plan(ctx, ep, step) -> None:
            ctx.progress(len(ep.bumped), budget, f"plan {len(ep.plans)}: subgoal {step.subgoal}")
            ws.emit("navigate_step", id=nav_id, index=len(ep.plans) - 1, at=step.at, plan=step.plan,
                    executed=step.executed, collided=step.collided, closest=step.closest, subgoal=step.subgoal,
                    distance_frames=round(step.distance_frames, 2), seconds=round(step.seconds, 3),
                    steps=len(ep.bumped), budget=budget, collisions=int(sum(ep.bumped)),
                    imagined=data_url(step.imagined), seen=data_url(step.seen))

        def fn(ctx):
            ep = navigator.run(body.planner, world_map, start, goal, route=route,
                               on_plan=lambda ep, step: on_plan(ctx, ep, step))
            record = {"id": nav_id, "world": {"family": ws.family, "seed": int(ws.seed)},
                      **ep.to_dict(config.success_radius), "config": {"route_spacing": config.route_spacing,
                                                                      "execute": config.execute, "n": config.n_samples,
                                                                      "success_radius": config.success_radius}}
            self.results.put(nav_id, record)
            ws.emit("navigate_done", id=nav_id, **ep.summary(config.success_radius))
            return record

        def on_done(job: Job) -> None:
            if job.status != "done":
                ws.emit("navigate_failed", id=nav_id, status=job.status, error=job.error)

        images = tensor_to_images(navigator.views(world_map, route.nodes))
        ws.emit("navigate_started", id=nav_id, planner=body.planner, route=route.nodes.tolist(),
                route_m=round(route.length, 2), budget=budget, route_images=[data_url(im) for im in images])
        per_plan = ex.engine.cost_s(1, s.steps, body.n, decoded=1) if body.planner != "nomad" else 0.1
        estimate = per_plan * budget / config.execute
        return ex.queue.submit("navigate", fn, owner=ws.id, estimate_s=estimate, timeout_s=NAVIGATION_TIMEOUT_S,
                               on_done=on_done)
