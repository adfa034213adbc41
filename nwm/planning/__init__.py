"""Planning with the world model: constraints as data, the energy (Eq. 3), CEM and policy-sample ranking.

    from nwm.planning import CEMConfig, Energy, ForbiddenCircle, ForwardFirst, plan_cem
    energy = Energy(wm, goal_image=goal, similarity="latent",
                    constraints=[ForwardFirst(), ForbiddenCircle(center=(2, 0), radius=0.5)])
    result = plan_cem(wm, context_latents, energy, CEMConfig(), start_pose=start, seed=0)
    result.steps, result.feasible, result.message, result.iterations[-1].elites

A perfect world model of the embedded world behind the same interface (the renderer's true frames, encoded):
``nwm.planning.oracle.OracleWorldModel``; ``DatasetOracle`` binds it to a world dataset's maps.

Policies to rank (NoMaD, or the goal-blind fallback) come from ``nwm.planning.policy.load_policy``; the
paper's navigation protocol (Table 2, constraints of Table 3) is ``nwm.planning.navigation_eval``.
"""
from nwm.planning.cem import CEMConfig, CEMIteration, CEMResult, OFFICIAL_INIT, official_params_to_steps, plan_cem
from nwm.planning.constraints import (CONSTRAINTS, Constraint, ConstraintReport, ForbiddenCircle, ForbiddenPolygon,
                                      ForwardFirst, LeftRightFirst, MaxSpeed, MaxTurnRate, NoLeftTurns,
                                      StraightThenForward, constraint_from_dict, evaluate, forbidden_zones,
                                      project, satisfied, to_world, violating_steps, violations,
                                      waypoints_to_steps)
from nwm.planning.energy import SIMILARITIES, Energy, EnergyTerms, Similarity, make_similarity, score_candidates
from nwm.planning.oracle import DatasetOracle, OracleWorldModel
from nwm.planning.ranking import RankingResult, rank_policy_samples

__all__ = [
    "CEMConfig", "CEMIteration", "CEMResult", "OFFICIAL_INIT", "official_params_to_steps", "plan_cem",
    "CONSTRAINTS", "Constraint", "ConstraintReport", "ForbiddenCircle", "ForbiddenPolygon", "ForwardFirst",
    "LeftRightFirst", "MaxSpeed", "MaxTurnRate", "NoLeftTurns", "StraightThenForward", "constraint_from_dict",
    "evaluate", "project", "satisfied", "to_world", "violations",
    "violating_steps", "forbidden_zones",
    "waypoints_to_steps", "SIMILARITIES", "Energy", "EnergyTerms", "Similarity", "make_similarity",
    "score_candidates", "DatasetOracle", "OracleWorldModel", "RankingResult", "rank_policy_samples",
]
