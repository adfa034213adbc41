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


CHOSEN_PLANNING = "navigation_validation_policy_noise.json"  # CEM in the policy's latent space
PER_STEP_PLANNING = "navigation_validation_latent.json"       # the default before it: CEM per step


def test_the_planning_defaults_are_the_validation_records_settings():
    from nwm.planning.energy import DEFAULT_SIMILARITY
    from server.planning_host import PLANNING_TIME_SKIP
    from server.schemas import PlanRequest
    chosen = record(CHOSEN_PLANNING)
    assert chosen["provenance"]["dataset"]["path"] == VALIDATION_WORLD
    assert chosen["provenance"]["dataset"]["world"] == "validation"
    settings, cem = chosen["settings"], chosen["settings"]["cem"]
    assert settings["similarity"] == DEFAULT_SIMILARITY
    assert settings["time_skip"] == cem["time_skip"] == PLANNING_TIME_SKIP
    fields = PlanRequest.model_fields
    for name, key in (("n", "n_candidates"), ("topk", "topk"), ("iterations", "iterations"),
                      ("repeats", "repeats"), ("parameterisation", "parameterisation"), ("first", "first")):
        assert fields[name].default == cem[key], name


def test_the_test_maps_were_scored_with_the_settings_chosen_on_the_validation_world():
    """docs/results/navigation_test.json (Table 2 in docs/planning.md): the test world, at least 150 examples, and
    the planners' settings exactly those of the chosen validation record."""
    chosen, scored = record(CHOSEN_PLANNING), record("navigation_test.json")
    assert scored["provenance"]["dataset"]["world"] == "test" and scored["n"] >= 150
    for key in ("similarity", "time_skip", "sample_counts", "rank_repeats", "cem", "seed"):
        assert scored["settings"][key] == chosen["settings"][key], key


def test_the_planning_time_skip_is_the_better_of_the_validation_comparisons():
    """The same validation examples and pools, the goal frame imagined in one prediction (skip 8) or in eight (1):
    each similarity's best-ranked sample is nearer the goal at the skip the planners use."""
    from server.planning_host import PLANNING_TIME_SKIP
    chosen, other = record("validation_similarities_skip8.json"), record("validation_similarities_skip1.json")
    assert (chosen["time_skip"], other["time_skip"]) == (PLANNING_TIME_SKIP, 1)
    assert chosen["dataset"] == other["dataset"] == VALIDATION_WORLD and chosen["n"] == other["n"]
    for name, row in chosen["similarities"].items():
        assert row["ate"]["mean"] < other["similarities"][name]["ate"]["mean"], name


def test_no_similarity_beats_the_default_on_the_imagined_views_of_the_validation_world():
    """One pool of 32 per example scored by every similarity on imagined and on true views: on the imagined
    ones (what planning meets) none is below latent MSE by 2 standard errors of the paired difference, while
    on the true views the shift-tolerant one is (what the record says: the energy would read a better view)."""
    from nwm.planning.energy import DEFAULT_SIMILARITY
    compared = record("validation_similarities_oracle.json")
    assert compared["dataset"] == VALIDATION_WORLD and compared["n"] >= 80 and DEFAULT_SIMILARITY == "latent"
    for name, row in compared["similarities"].items():
        assert row["ate_vs_latent"]["mean"] >= -2 * row["ate_vs_latent"]["se"], name
    shift = compared["oracle_similarities"]["latent_shift"]["ate_vs_latent"]
    assert shift["mean"] < -2 * shift["se"]


def paired_cem_ate(other: dict, baseline: dict) -> np.ndarray:
    """Per example, ``other``'s CEM ATE minus ``baseline``'s (the same validation examples)."""
    base = {(e["traj_name"], e["curr_time"]): e["errors"]["nwm_cem"]["ate"] for e in baseline["examples"]}
    diff = np.array([e["errors"]["nwm_cem"]["ate"] - base[(e["traj_name"], e["curr_time"])]
                     for e in other["examples"]])
    assert len(diff) == baseline["n"]
    return diff


def two_se_below_zero(diff: np.ndarray) -> bool:
    return diff.mean() < -2 * diff.std(ddof=1) / np.sqrt(len(diff))


@pytest.mark.parametrize("rejected", ["navigation_validation.json", "navigation_validation_goal_distance.json",
                                      PER_STEP_PLANNING])
def test_the_chosen_planning_record_beats_what_it_replaced_on_the_same_examples(rejected):
    """The official straight-line CEM (PSNR energy), the learned goal distance and CEM per step, each measured on
    the same validation examples: the chosen settings' CEM ATE is lower than theirs, and lower than per step's by
    more than two standard errors of the paired difference."""
    chosen, other = record(CHOSEN_PLANNING), record(rejected)
    assert other["provenance"]["dataset"]["path"] == VALIDATION_WORLD and other["n"] == chosen["n"]
    assert chosen["methods"]["nwm_cem"]["ate"]["mean"] < other["methods"]["nwm_cem"]["ate"]["mean"]
    if rejected == PER_STEP_PLANNING:
        assert two_se_below_zero(paired_cem_ate(chosen, other))


CEM_LEVERS = {  # record of a lever tried on the validation world -> (its baseline's record, the setting it changed)
    "navigation_validation_cem_final_best.json": (PER_STEP_PLANNING, "final", "best"),
    "navigation_validation_cem_n64_it3.json": (PER_STEP_PLANNING, "n_candidates", 64),
    "navigation_validation_look_around3.json": (PER_STEP_PLANNING, "look_around", [0.0, -0.6, 0.6]),
    "navigation_validation_look_around5.json": (PER_STEP_PLANNING, "look_around", [0.0, -0.6, -0.3, 0.3, 0.6]),
    "navigation_validation_noise_final_best.json": (CHOSEN_PLANNING, "final", "best"),
    "navigation_validation_noise_n64_it3.json": (CHOSEN_PLANNING, "n_candidates", 64),
    "navigation_validation_noise_it1.json": (CHOSEN_PLANNING, "iterations", 1),
    "navigation_validation_noise_top10.json": (CHOSEN_PLANNING, "topk", 10),
    "navigation_validation_noise_repeats2.json": (CHOSEN_PLANNING, "repeats", 2),
    "navigation_validation_noise_n16.json": (CHOSEN_PLANNING, "n_candidates", 16),
    "navigation_validation_noise_skip4.json": (CHOSEN_PLANNING, "time_skip", 4),
    "navigation_validation_noise_ddim1.json": (CHOSEN_PLANNING, "steps", 1),
    "navigation_validation_noise_ddim1_n64.json": ("navigation_validation_noise_ddim1.json", "n_candidates", 64),
}


@pytest.mark.parametrize("lever", sorted(CEM_LEVERS))
def test_no_planning_lever_left_out_beat_its_baseline_cem_by_two_standard_errors(lever):
    """Each lever's record: the same validation examples and pools as its baseline's with one setting changed;
    its CEM's paired ATE difference is within two standard errors, and the defaults keep the chosen setting."""
    from nwm.planning.energy import Energy
    from nwm.planning.navigation_eval import NavigationSettings
    baseline_name, key, value = CEM_LEVERS[lever]
    baseline, other = record(baseline_name), record(lever)
    assert other["provenance"]["dataset"]["path"] == VALIDATION_WORLD
    settings = {**other["settings"], **other["settings"]["cem"]}
    default = {"look_around": [0.0], **baseline["settings"], **baseline["settings"]["cem"]}  # it looked ahead
    assert settings[key] == value != default[key]
    assert not two_se_below_zero(paired_cem_ate(other, baseline)), f"{lever} beat its baseline's CEM: adopt it"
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
