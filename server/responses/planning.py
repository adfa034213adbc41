"""Rankings and CEM plans (``server.planning_host``) and closed-loop navigations (``server.navigation_host``)."""
from __future__ import annotations

from typing import Annotated, Any, Literal, Optional

from pydantic import Field

from server.responses.base import LIST, JobTiming, Out, Triple
from server.schemas import (MAX_LOOKS, MAX_ZONES, PLANNING_WORLD_MODEL_HELP, Finite, PlanningSettings,
                            PlanningWorldModel, WorldRef)


class Presets(Out):
    presets: list[dict[str, Any]] = Field(..., max_length=64)


class PlanningPolicy(Out):
    """The policy whose samples a ranking scores (or CEM starts from): the shipped NoMaD, or the goal-blind
    fallback when none is shipped."""
    name: str = Field(..., max_length=128)
    uses_goal: bool
    fallback: bool


class PlanningAsked(Out):
    """What a ranking or plan was asked, as it ran (its seed resolved): the echo every result starts with."""
    kind: Literal["rank", "plan"]
    world: WorldRef
    start: Triple
    goal: Triple
    seed: int = Field(..., ge=0)
    preset: Optional[str] = Field(..., max_length=64)
    forbidden: list[Annotated[list[Finite], Field(min_length=4, max_length=4)]] = Field(..., max_length=MAX_ZONES)
    forbidden_circles: list[Triple] = Field(..., max_length=MAX_ZONES)
    n: int = Field(..., ge=1)
    horizon: int = Field(..., ge=1)
    world_model: PlanningWorldModel = Field(..., description=f"the one that planned: {PLANNING_WORLD_MODEL_HELP}")
    look_around: list[Finite] = Field(..., max_length=MAX_LOOKS, description="the yaw offsets (rad) its energy "
                                                                             "looked around by, 0 first")
    policy: Optional[PlanningPolicy] = Field(None, description="left out when no policy proposed (CEM from noise)")
    settings: Optional[PlanningSettings] = Field(None, description="as the model ran them")


class Candidate(Out):
    """One candidate path: its energy (null: infinite, a hard constraint broken), the colour the page and the scene
    give it, its poses and steps, and how far its end lies from the goal pose (the truth a map knows)."""
    index: int = Field(..., ge=0)
    energy: Optional[Finite]
    feasible: bool
    colour: list[int] = Field(..., min_length=3, max_length=3)
    violations: int = Field(..., ge=0)
    rank: Optional[int] = Field(None, ge=0, description="a ranking's: its place by energy")
    poses: list[Triple] = Field(..., max_length=LIST)
    steps: list[Triple] = Field(..., max_length=LIST)
    goal_error_m: Finite = Field(..., ge=0)


class CEMIteration(Out):
    index: int = Field(..., ge=0)
    best_energy: Optional[Finite]
    energies: list[Optional[Finite]] = Field(..., max_length=LIST)
    elites: list[int] = Field(..., max_length=LIST)
    feasible: list[bool] = Field(..., max_length=LIST)
    poses: list[list[Triple]] = Field(..., max_length=LIST)


class PlanPath(Out):
    """CEM's plan: its energy, whether it keeps the hard constraints, where it came from, its poses and steps."""
    energy: Optional[Finite]
    feasible: bool
    source: str = Field(..., max_length=64)
    poses: list[Triple] = Field(..., max_length=LIST)
    steps: list[Triple] = Field(..., max_length=LIST)


class PlanningOut(PlanningAsked):
    """A ranking (``kind`` rank: ``order``, ``all_rejected``, ``note``) or a CEM plan (``kind`` plan:
    ``iterations``, ``plan``, ``energy_curve``) of ``server.planning_host``: the candidates, the best, energies.
    Fields of the other kind are left out."""
    id: str = Field(..., max_length=64)
    candidates: list[Candidate] = Field(..., max_length=LIST)
    best: int = Field(..., ge=0)
    energy_truth_spearman: Optional[Finite] = Field(..., description="Spearman of energy with the distance to the "
                                                                     "goal over the pool (null: under 3 finite)")
    message: str = Field(..., max_length=4096)
    timing: Optional[JobTiming] = None
    order: Optional[list[int]] = Field(None, max_length=LIST)
    all_rejected: Optional[bool] = None
    note: Optional[str] = Field(None, max_length=1024)
    iterations: Optional[list[CEMIteration]] = Field(None, max_length=64)
    plan: Optional[PlanPath] = None
    energy_curve: Optional[list[Optional[Finite]]] = Field(None, max_length=LIST)


class NavigationPlan(Out):
    """One plan of a navigation: where the robot stood, the route nodes it localised to, the plan's world poses
    and the executed ones, whether each executed step met a wall, and how long the plan took."""
    at: list[Finite] = Field(..., min_length=3, max_length=3)
    closest: int = Field(..., ge=0)
    subgoal: int = Field(..., ge=0)
    distance_frames: Finite
    plan: list[list[Finite]] = Field(..., max_length=64)
    executed: list[list[Finite]] = Field(..., max_length=8)
    collided: list[bool] = Field(..., max_length=8)
    seconds: Finite = Field(..., ge=0)


class NavigationOut(Out):
    """A closed-loop navigation (``server.navigation_host``): the route, every plan, the path driven, the outcome."""
    id: str = Field(..., max_length=64)
    world: dict[str, Any]
    planner: str = Field(..., max_length=32)
    start: list[Finite] = Field(..., min_length=3, max_length=3)
    goal: list[Finite] = Field(..., min_length=3, max_length=3)
    route: list[list[Finite]] = Field(..., max_length=4096, description="the route's nodes (x, y, yaw)")
    shortest_m: Finite = Field(..., ge=0)
    poses: list[list[Finite]] = Field(..., max_length=100_000, description="the start and every executed pose")
    bumped: list[bool] = Field(..., max_length=100_000, description="per executed step: it met a wall")
    plans: list[NavigationPlan] = Field(..., max_length=100_000)
    arrived: bool = Field(..., description="the robot believed it had arrived (else its step budget ran out)")
    budget: int = Field(..., ge=0)
    success: bool = Field(..., description="it ended within success_radius of the goal")
    spl: Finite = Field(..., ge=0, le=1)
    final_error_m: Finite = Field(..., ge=0)
    collisions: int = Field(..., ge=0)
    steps: int = Field(..., ge=0)
    n_plans: int = Field(..., ge=0)
    path_m: Finite = Field(..., ge=0)
    path_over_shortest: Finite = Field(..., ge=0)
    seconds_per_plan: Finite = Field(..., ge=0)
    config: dict[str, Finite]
