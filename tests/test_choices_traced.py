"""Every default and every shipped choice traces to a validation-world record in docs/results/ (issue 23): the
record was scored on the validation world (never the test maps), it holds the value the code defaults to, and
its own figures pick that value by the rule it states. A default changed without a new record fails here."""
import json
import sys
from pathlib import Path

import numpy as np
import pytest

from nwm.train.common import load_config, with_overrides

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "docs" / "results"
VALIDATION_WORLD = "data/embedded-val"
sys.path.insert(0, str(ROOT))


def record(name: str) -> dict:
    return json.loads((RESULTS / name).read_text())


def test_the_default_sampler_is_the_frontier_records_choice():
    from bench.bench_frontier import choose_default
    from nwm.diffusion import DEFAULT_SAMPLER_KIND, DEFAULT_SAMPLER_STEPS, default_timestep_spacing
    frontier = record("frontier.json")
    assert frontier["data"] == VALIDATION_WORLD
    chosen = frontier["chosen"]
    assert choose_default(frontier["rows"]) == chosen  # the rule, applied to the record's own rows
    predict_v = load_config(ROOT / "configs/embedded_world_model.yaml")["diffusion"]["predict_v"]
    assert (chosen["sampler"], chosen["steps"], chosen["timestep_spacing"]) == (
        DEFAULT_SAMPLER_KIND, DEFAULT_SAMPLER_STEPS, default_timestep_spacing(predict_v))


def test_the_planning_defaults_are_the_validation_records_settings():
    from nwm.planning.energy import DEFAULT_SIMILARITY
    from server.planning_host import PLANNING_TIME_SKIP
    from server.schemas import PlanRequest
    chosen = record("navigation_validation_latent.json")
    assert chosen["provenance"]["dataset"]["path"] == VALIDATION_WORLD
    assert chosen["provenance"]["dataset"]["world"] == "validation"
    settings, cem = chosen["settings"], chosen["settings"]["cem"]
    assert settings["similarity"] == DEFAULT_SIMILARITY
    assert settings["time_skip"] == cem["time_skip"] == PLANNING_TIME_SKIP
    fields = PlanRequest.model_fields
    for name, key in (("n", "n_candidates"), ("topk", "topk"), ("iterations", "iterations"),
                      ("repeats", "repeats"), ("parameterisation", "parameterisation"), ("first", "first")):
        assert fields[name].default == cem[key], name


def test_the_planning_time_skip_is_the_better_of_the_validation_comparisons():
    """The same validation examples and pools, the goal frame imagined in one prediction (skip 8) or in eight (1):
    each similarity's best-ranked sample is nearer the goal at the skip the planners use."""
    from server.planning_host import PLANNING_TIME_SKIP
    chosen, other = record("validation_similarities_skip8.json"), record("validation_similarities_skip1.json")
    assert (chosen["time_skip"], other["time_skip"]) == (PLANNING_TIME_SKIP, 1)
    assert chosen["dataset"] == other["dataset"] == VALIDATION_WORLD and chosen["n"] == other["n"]
    for name, row in chosen["similarities"].items():
        assert row["ate"]["mean"] < other["similarities"][name]["ate"]["mean"], name


@pytest.mark.parametrize("rejected", ["navigation_validation.json", "navigation_validation_goal_distance.json"])
def test_the_chosen_planning_record_beats_what_it_replaced_on_the_same_examples(rejected):
    """The official straight-line CEM (PSNR energy) and the learned goal distance, each measured on the same
    validation examples: the chosen settings' CEM ATE is lower than theirs."""
    chosen, other = record("navigation_validation_latent.json"), record(rejected)
    assert other["provenance"]["dataset"]["path"] == VALIDATION_WORLD and other["n"] == chosen["n"]
    assert chosen["methods"]["nwm_cem"]["ate"]["mean"] < other["methods"]["nwm_cem"]["ate"]["mean"]


CEM_LEVERS = {  # record of a search or energy lever tried on the validation world -> the setting it changed
    "navigation_validation_cem_final_best.json": ("final", "best"),
    "navigation_validation_cem_n64_it3.json": ("n_candidates", 64),
    "navigation_validation_look_around3.json": ("look_around", [0.0, -0.6, 0.6]),
    "navigation_validation_look_around5.json": ("look_around", [0.0, -0.6, -0.3, 0.3, 0.6]),
}


@pytest.mark.parametrize("lever", sorted(CEM_LEVERS))
def test_no_planning_lever_left_out_beat_the_default_cem_by_two_standard_errors(lever):
    """Each lever's record: the same validation examples and pools as the chosen settings' with one setting changed;
    its CEM's paired ATE difference is within two standard errors, and the defaults keep the chosen setting."""
    from nwm.planning.energy import Energy
    from nwm.planning.navigation_eval import NavigationSettings
    chosen, other = record("navigation_validation_latent.json"), record(lever)
    assert other["provenance"]["dataset"]["path"] == VALIDATION_WORLD
    key, value = CEM_LEVERS[lever]
    settings = {**other["settings"], **other["settings"]["cem"]}
    default = {"look_around": [0.0], **chosen["settings"], **chosen["settings"]["cem"]}  # it looked straight ahead
    assert settings[key] == value != default[key]
    base = {(e["traj_name"], e["curr_time"]): e["errors"]["nwm_cem"]["ate"] for e in chosen["examples"]}
    diff = np.array([e["errors"]["nwm_cem"]["ate"] - base[(e["traj_name"], e["curr_time"])]
                     for e in other["examples"]])
    assert len(diff) == chosen["n"]
    assert diff.mean() > -2 * diff.std(ddof=1) / np.sqrt(len(diff)), f"{lever} beat the default CEM: adopt it"
    assert NavigationSettings().look_around == (0.0,) and Energy.__init__.__kwdefaults__["look_around"] == (0.0,)


def test_the_shipped_recipe_is_the_recipe_records_baseline():
    """docs/results/recipe.json: every arm trained from the shipped config with one departure and scored on the
    validation world; the shipped config holds none of the departures, and no departure beat it on PSNR at
    either horizon by more than two standard errors of the paired difference."""
    from bench.bench_recipe import ARMS
    recipe = record("recipe.json")
    assert recipe["eval"]["data"] == VALIDATION_WORLD
    assert set(recipe["arms"]) == set(ARMS)
    config = load_config(ROOT / recipe["config"])
    for arm, result in recipe["arms"].items():
        assert result["overrides"] == ARMS[arm]
        if arm == "shipped":
            continue
        assert with_overrides(config, ARMS[arm]) != config, f"the shipped config already holds {arm}"
        for horizon, delta in result["delta_vs_shipped"].items():
            psnr = delta["psnr"]
            assert psnr["mean"] < 2 * psnr["se"], f"{arm} beats the shipped recipe at {horizon}: {psnr}"
