"""The headline figures: which keys of a record make which figure (the mapping, described in ``server.card``),
and the interval maths that says whether each beats its baseline."""
from __future__ import annotations

import math
from pathlib import Path
from typing import NamedTuple, Optional

from server.card.records import Plan, Records, clip, dig, finite, whole

Z_95 = 1.959964   # the 95 % normal interval, as nwm.metrics.stats

# --- the mapping: which keys make which figure ------------------------------------------------------------
# Baselines and nulls of an eval record (nwm/evaluate.py, docs/design.md#evaluation-rules), in words.
BASELINES = {
    "copy": "copy-last frame",
    "mean": "training set's mean frame",
    "blur": "blur null: views jittered around the true pose, averaged",
    "shuffled": "shuffled actions",
}
# One-shot figures: (name, horizon k, (metric, baseline) pairs tried in order, unit, scale, digits). The first pair
# the record holds both sides of is shown: the stricter ones (hard retrieval, the blur null) are in the newer records.
ONE_SHOT = (
    ("Frame PSNR", 4, (("psnr", "copy"),), "dB", 1.0, 2),
    ("Pose retrieval", 4, (("hard_hit", "blur"), ("hit", "copy")), "%", 100.0, 1),
    ("Frame PSNR", 8, (("psnr", "blur"), ("psnr", "copy")), "dB", 1.0, 2),
)
METRIC_WORDS = {"psnr": "", "hit": "coarse candidates", "hard_hit": "hard candidates"}
CHANCE_KEYS = {"hit": "coarse_chance", "hard_hit": "hard_chance"}
# The last step of the step-by-step rollout (block 1) with this feedback, against the mean frame.
ROLLOUT = ("latent", "mean")
# Planning figures from a policy's table2: (name, method key prefix (the variant with the most samples is shown),
# against). Planning by the world model alone (CEM, ``nwm_cem``) is stated among the limits when it loses to the
# policy (server.card.compose.cem_limit).
PLANNING = (
    ("Planning ATE, ranking the policy's samples", "nwm_policy_x", "policy"),
)


class Baseline(NamedTuple):
    name: str
    value: float
    se: Optional[float] = None


def headline(records: Records) -> list[dict]:
    """The figures of the evaluation records: the one-shot ones, the action check and the rollout's last step."""
    figures = [one_shot_figure(records, *spec) for spec in ONE_SHOT]
    return [f for f in (*figures, action_figure(records), rollout_figure(records)) if f]


def one_shot_figure(records: Records, name, k, pairs, unit, scale, digits) -> Optional[dict]:
    found = one_shot_block(records, k, pairs)
    if not found:
        return None
    metric, against, where, block = found
    base, chance = block.get(f"{against}_{metric}"), block.get(CHANCE_KEYS.get(metric, ""))
    diff = dig(block, "differences", f"model-{against}", metric)
    words = METRIC_WORDS[metric]
    return figure(f"{name} {horizon_words(k, records.fps)}" + (f", {words}" if words else ""),
                  block[f"model_{metric}"] * scale, unit, digits, n=whole(block.get("n")),
                  source=f"{where}: one_shot.k{k}.model_{metric}",
                  baseline=Baseline(BASELINES[against], base * scale) if finite(base) else None,
                  difference=paired(diff, scale) if isinstance(diff, dict) else None, proportion=scale == 100.0,
                  aside=f"chance {chance * scale:.1f} %" if finite(chance) else None)


def one_shot_block(records: Records, k, pairs) -> Optional[tuple[str, str, str, dict]]:
    """(metric, baseline, where, one_shot.k<k>): the first pair, in the first record, that holds the model's and
    the baseline's value; else the first that holds the model's alone."""
    held = [(metric, against, where, block) for metric, against in pairs for where, block in records.one_shot(k)
            if finite(block.get(f"model_{metric}"))]
    both = (h for h in held if finite(h[3].get(f"{h[1]}_{h[0]}")))
    return next(both, held[0] if held else None)


def action_figure(records: Records) -> Optional[dict]:
    """How often the true action's frame is nearer the truth than a shuffled action's (one_shot.shuffled_actions)."""
    found = records.find("one_shot", "shuffled_actions")
    if not found or not finite(found[1].get("true_nearer_fraction")):
        return None
    where, sh = found
    ratio = sh.get("error_ratio")
    return figure(f"Action check {horizon_words(sh.get('k'), records.fps)}: the true action's frame is nearer the "
                  "truth", sh["true_nearer_fraction"] * 100.0, "% of examples", 1, n=whole(sh.get("n")),
                  source=f"{where}: one_shot.shuffled_actions",
                  baseline=Baseline("chance, were actions ignored", 50.0), proportion=True,
                  aside=f"its error is {ratio:.1f}x lower than with a shuffled action" if finite(ratio) else None)


def rollout_figure(records: Records) -> Optional[dict]:
    """The PSNR of the rollout's last step, against the mean frame's."""
    feedback, against = ROLLOUT
    found = records.rollout(feedback)
    if not found:
        return None
    where, r = found
    per_step = r.get("per_step") or {}
    model, base = last_step(per_step, "model_psnr"), last_step(per_step, f"{against}_psnr")
    if not finite(model):
        return None
    steps = len(per_step["model_psnr"])
    secs = f", {steps / r['fps']:g} s" if finite(r.get("fps")) and r["fps"] else ""
    diffs = dig(r, "differences", f"model-{against}", "psnr")
    return figure(f"Rollout PSNR at its last step ({steps} steps{secs}, {feedback} feedback)", model, "dB", 2,
                  n=whole(r.get("n")), source=f"{where}: rollouts[{feedback}, block 1].per_step.model_psnr",
                  baseline=Baseline(BASELINES[against], base) if finite(base) else None,
                  difference=paired(diffs[-1], 1.0) if isinstance(diffs, list) and diffs else None)


def last_step(per_step: dict, key: str):
    return (per_step.get(key) or [None])[-1]


def planning_figures(plan: Plan) -> list[dict]:
    """The planning error (ATE, lower is better) of each PLANNING method against the method it builds on."""
    methods, n = plan.table["methods"], whole(plan.table.get("n"))
    out = []
    for name, prefix, against in PLANNING:
        key = most_samples(methods, prefix)
        if key is None:
            continue
        m, b = methods[key], methods.get(against) or {}
        ate, base = m.get("ate") or {}, b.get("ate") or {}
        if not finite(ate.get("mean")):
            continue
        out.append(figure(f"{name} ({m.get('label') or key})", ate["mean"], "waypoint spacings", 2, n=n,
                          source=f"{plan.where}: table2.methods.{key}.ate",
                          baseline=Baseline(f"{b.get('label') or against} alone", base["mean"], base.get("se"))
                          if finite(base.get("mean")) else None,
                          difference=unpaired(ate, base, n), se=ate.get("se") if finite(ate.get("se")) else None,
                          higher_better=False))
    return out


def meter_figures(meters: list[tuple[str, dict]]) -> list[dict]:
    """The hallucination meter as a detector of the worst quarter of frames (AUROC, chance 0.5) on each world it
    was scored on (records of `nwm eval --meter`, the validation world's choices applied)."""
    out = []
    for where, rec in meters:
        scored = dig(rec, "scored", "rollouts", "calibration") or {}
        auc, chosen = scored.get("auroc_worst_quarter") or {}, rec.get("chosen") or {}
        if not all(finite(auc.get(k)) for k in ("value", "lo", "hi")):
            continue
        world = dig(rec, "world", "world") or Path(str(dig(rec, "world", "path") or "a dataset")).name
        words = {"validation": "the validation world", "test": "the test maps"}.get(world, f"the {world} dataset")
        out.append(figure(f"Hallucination meter on {words}: finds the worst quarter of frames "
                          f"({chosen.get('samples')} samples, rollouts of {dig(rec, 'settings', 'rollout_steps')})",
                          auc["value"], "AUROC", 2, n=scored.get("n"), source=f"{where}: scored.rollouts.calibration",
                          baseline=Baseline("chance", 0.5), interval={"lo": auc["lo"], "hi": auc["hi"],
                                                                      "level": 0.95, "kind": "bootstrap"}))
    return out


def most_samples(methods: dict, prefix: str) -> Optional[str]:
    """Of the methods ``<prefix><samples>`` (nwm_policy_x16, nwm_policy_x32), the one with the most samples."""
    keys = [m for m in methods if m.startswith(prefix) and m[len(prefix):].isdigit()]
    return max(keys, key=lambda m: int(m[len(prefix):])) if keys else None


def horizon_words(k, fps) -> str:
    if not isinstance(k, int):
        return ""
    return f"{k} frame{'s' if k != 1 else ''} ahead" + (f" ({k / fps:g} s)" if fps else "")


# --- a figure and its interval ----------------------------------------------------------------------------
def figure(name, value, unit, digits, *, n=None, source="", baseline: Optional[Baseline] = None, difference=None,
           se=None, proportion=False, higher_better=True, aside=None, interval: Optional[dict] = None) -> dict:
    """A headline figure: its value (and standard error), its baseline, the difference and its 95 % interval
    (paired where the record pairs them; for a proportion (in %) of n, the binomial standard error and the Wilson
    interval of the value; else the record's own ``interval`` of the value, e.g. a bootstrap's), a verdict and the
    sentence that says it, ending with ``aside``."""
    if proportion and n:
        se, interval = binomial(value, n)
    said = said_of(value, unit, digits, se, interval, baseline, difference) + (f"; {aside}" if aside else "")
    return {"name": clip(name, 160), "value": round(float(value), 6), "unit": unit,
            "se": None if se is None else round(se, 6), "interval": interval, "n": n,
            "baseline": None if not baseline else {
                "name": clip(baseline.name, 160), "value": round(float(baseline.value), 6),
                "se": None if baseline.se is None else round(float(baseline.se), 6)},
            "difference": difference, "verdict": verdict(difference, interval, baseline, higher_better),
            "said": clip(said, 400), "source": clip(source, 300)}


def verdict(difference, interval, baseline, higher_better) -> str:
    """Better or worse than the baseline where the 95 % interval of the difference (else of the value, against the
    baseline's value) clears it; within error where it does not."""
    if difference and finite(difference.get("lo")) and finite(difference.get("hi")):
        lo, hi, ref = difference["lo"], difference["hi"], 0.0
    elif interval and baseline and finite(baseline.value):
        lo, hi, ref = interval["lo"], interval["hi"], baseline.value
    else:
        return "no interval"
    if lo > ref:
        return "better" if higher_better else "worse"
    if hi < ref:
        return "worse" if higher_better else "better"
    return "within error"


def said_of(value, unit, digits, se, interval, baseline, difference) -> str:
    """'23.87 dB vs 15.33 (copy-last frame): +8.54 ± 0.12, paired, 95 % +8.30 to +8.78'."""
    fmt = lambda v: f"{v:.{digits}f}"
    pm = lambda s: f" ± {s:.{digits}f}" if s is not None else ""
    said = fmt(value) + pm(se) + f" {unit}"
    if interval:
        said += f" (95 % {fmt(interval['lo'])}–{fmt(interval['hi'])})"
    if baseline:
        said += f" vs {fmt(baseline.value)}{pm(baseline.se)} ({baseline.name})"
    if difference:
        d = difference
        said += f": {d['mean']:+.{digits}f}"
        if finite(d.get("se")):
            said += (f"{pm(d['se'])}, {'paired' if d['paired'] else 'unpaired'}, "
                     f"95 % {d['lo']:+.{digits}f} to {d['hi']:+.{digits}f}")
    return said


def paired(d: dict, scale: float) -> Optional[dict]:
    """A record's paired difference (mean, se, 95 % interval), scaled as its figure."""
    if not finite(d.get("mean")):
        return None
    s = lambda v: v * scale if finite(v) else None
    return {"mean": s(d["mean"]), "se": s(d.get("se")), "lo": s(d.get("lo")), "hi": s(d.get("hi")),
            "n": whole(d.get("n")), "paired": True}


def unpaired(a: dict, b: dict, n: Optional[int] = None) -> Optional[dict]:
    """a - b of two independent means ({mean, se}), with its standard error and 95 % normal interval; None
    unless all four are finite."""
    if not all(finite(x) for x in (a.get("mean"), a.get("se"), b.get("mean"), b.get("se"))):
        return None
    mean, se = a["mean"] - b["mean"], math.hypot(a["se"], b["se"])
    return {"mean": mean, "se": se, "lo": mean - Z_95 * se, "hi": mean + Z_95 * se, "n": n, "paired": False}


def binomial(percent: float, n: int) -> tuple[float, dict]:
    """The standard error and the 95 % Wilson interval of a proportion, in %, of n examples."""
    p = percent / 100.0
    se = 100.0 * math.sqrt(max(p * (1 - p), 0.0) / n)
    lo, hi = wilson(p, n)
    return se, {"lo": lo * 100.0, "hi": hi * 100.0, "level": 0.95, "kind": "Wilson (binomial)"}


def wilson(p: float, n: int, z: float = Z_95) -> tuple[float, float]:
    den = 1 + z * z / n
    mid = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return max(mid - half, 0.0), min(mid + half, 1.0)
