"""The request vocabulary: the names each settings field accepts and the values each numeric field accepts,
read from the schemas' own types and bounds so that the page's menus and forms check exactly what the API
validates (the page has no build step to copy them in)."""
from typing import get_args

from fastapi import APIRouter

from server import responses as R
from server.deps import ExplorerDep
from server.limits import request_limits
from server.schemas import Family, Feedback, PlanningWorldModel, SamplerKind, TimestepSpacing

router = APIRouter(prefix="/api", tags=["options"])


@router.get("/options", response_model=R.Options, summary="The names the settings fields accept, the values each numeric field accepts, and the server's sampler defaults")
def options(ex: ExplorerDep):
    return {"samplers": list(get_args(SamplerKind)), "timestep_spacings": list(get_args(TimestepSpacing)),
            "feedback_modes": list(get_args(Feedback)),
            "world_models": list(get_args(PlanningWorldModel)), "families": list(get_args(Family)),
            # The spacing has no server default: each model has its own (its card's default_timestep_spacing).
            "defaults": {"sampler": ex.settings.default_sampler, "steps": ex.settings.default_sampler_steps},
            "limits": {name: limit.to_json() for name, limit in request_limits(ex.settings).items()}}
