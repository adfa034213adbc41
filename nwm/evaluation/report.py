"""What ``nwm eval`` shows a reader: the printed table (every score beside its baselines and nulls, every
difference with its standard error) and the grid of rollouts."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from nwm.data.transforms import tensor_to_images
from nwm.metrics.perceptual import PERCEPTUAL

SOURCES = {  # one-shot rows, in order: JSON prefix -> what the table calls it
    "model": "model", "official": "model, official sampler", "copy": "copy-last", "mean": "mean frame",
    "blur": "blur null (oracle, 12 views)", "shuffled": "shuffled actions", "ae": "autoencoder (ceiling)",
}
DIFFERENCE_UNITS = {"psnr": (1.0, 2, " dB"), "ssim": (1.0, 3, ""), "hit": (100.0, 1, " pts"),
                    "hard_hit": (100.0, 1, " pts")}


def rollout_grid_png(path, rollout_result) -> Path:
    """Rows of ground truth and prediction for several held-out rollouts (what the README shows)."""
    import cv2
    last, targets, frames = rollout_result["_examples"]
    rows = []
    for i in range(targets.shape[0]):
        gt = np.concatenate([tensor_to_images(last[i:i + 1])[0]] + list(tensor_to_images(targets[i])), 1)
        pr = np.concatenate([tensor_to_images(last[i:i + 1])[0]] + list(tensor_to_images(frames[i])), 1)
        rows += [gt, pr, np.full((4, gt.shape[1], 3), 255, np.uint8)]
    grid = np.concatenate(rows, 0)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), cv2.cvtColor(cv2.resize(grid, None, fx=2, fy=2, interpolation=cv2.INTER_NEAREST),
                                        cv2.COLOR_RGB2BGR))
    return path


def _diff(d: dict | None, metric: str) -> str:
    if d is None:
        return "n/a"
    scale, digits, unit = DIFFERENCE_UNITS.get(metric, (1.0, 3, ""))
    se = "?" if d["se"] is None else f"{d['se'] * scale:.{digits}f}"
    lo_hi = "" if d["lo"] is None else f" [{d['lo'] * scale:+.{digits}f}, {d['hi'] * scale:+.{digits}f}]"
    return f"{d['mean'] * scale:+.{digits}f} ± {se}{unit}{lo_hi}"


def world_line(results: dict) -> str:
    """Which world was scored: the folder, and its kind when the dataset says (validation or test maps)."""
    world = (results.get("provenance") or {}).get("dataset") or {}
    kind = {"test": "the test maps (dataset seed 0)", "validation": f"a validation world (dataset seed "
            f"{world.get('dataset_seed')}, not the test maps)"}.get(world.get("world"), "a world of unknown kind")
    git = (results.get("provenance") or {}).get("git") or {}
    commit = f"; commit {git['commit'][:12]}{' (dirty)' if git.get('dirty') else ''}" if git else ""
    return f"scored {results['dataset']}: {kind}{commit}"


def _one_shot_lines(key: str, r: dict, sampler: str, official: str | None) -> list[str]:
    pct = lambda m: f"{100 * r[m]:5.1f}%" if m in r else "   n/a"
    official = f"; official sampler {official} on the first {r['official_n']}" if r.get("official_n") else ""
    lines = [f"one-shot {key} (n={r['n']}; sampler {sampler}{official})",
             f"  {'':<30}   PSNR   SSIM  retrieval coarse / hard  sharpness"]
    for source, label in SOURCES.items():
        if f"{source}_psnr" in r:
            lines.append(f"  {label:<30} {r[f'{source}_psnr']:6.2f}  {r[f'{source}_ssim']:.3f}      "
                         f"{pct(f'{source}_hit')} / {pct(f'{source}_hard_hit')}        {r[f'{source}_sharpness']:.2f}")
    if "hard_chance" in r:
        lines.append(f"  {'chance':<30} {'':6}  {'':5}      {pct('coarse_chance')} / {pct('hard_chance')}"
                     f"   ({r['hard_candidates']:.1f} hard candidates on average)")
    for pair, rows in r.get("differences", {}).items():
        a, b = pair.split("-")
        label = f"{SOURCES[a]} - {SOURCES[b]}" + (f" (n={rows['psnr']['n']})" if a == "official" else "")
        lines.append(f"  {label}: PSNR {_diff(rows.get('psnr'), 'psnr')}; SSIM {_diff(rows.get('ssim'), 'ssim')}"
                     + "".join(f"; {name} {_diff(rows[m], m)}" for m, name in (("hit", "coarse"), ("hard_hit", "hard"))
                               if m in rows))
    return lines


def _extra_metric_lines(key: str, r: dict) -> list[str]:
    lines = []
    for metric in PERCEPTUAL:
        if f"model_{metric}" in r:
            lines.append(f"  {key:<5} {metric} (lower is better) " + "/".join(
                name for name in SOURCES if f"{name}_{metric}" in r) + "  " + " ".join(
                f"{r[f'{name}_{metric}']:.3f}" for name in SOURCES if f"{name}_{metric}" in r))
    if r.get("model_fid") is not None:
        lines.append(f"  {key:<5} FID (lower is better) model {r['model_fid']:.2f}  AE {r['ae_fid']:.2f}")
    return lines


def _rollout_lines(ro: dict) -> list[str]:
    ps, diffs = ro["per_step"], ro.get("differences", {})
    names = [name for name in ("model", "copy", "mean", "blur") if f"{name}_psnr" in ps]
    hops = f", fed back every {ro['block']} steps" if ro.get("block", 1) > 1 else ""
    hops += f", fed-back frames noised by std {ro['context_noise']:g}" if ro.get("context_noise") else ""
    lines = [f"rollout {ro['steps']} steps at {ro['fps']} fps, {ro['feedback']} feedback{hops} (n={ro['n']}): "
             f"PSNR, SSIM and sharpness per step {' / '.join(names)}; paired PSNR differences"]
    for i in range(ro["steps"]):
        per = lambda metric, fmt: " / ".join(format(ps[f"{name}_{metric}"][i], fmt) for name in names)
        perceptual = "".join(f"   {m} {per(m, '.3f')}" for m in PERCEPTUAL if f"model_{m}" in ps)
        stated = "".join(f"   {pair} {_diff(d['psnr'][i], 'psnr')}" for pair, d in diffs.items())
        lines.append(f"  step {i + 1:2d}: {per('psnr', '5.2f')}   SSIM {per('ssim', '.3f')}   "
                     f"sharpness {per('sharpness', '.2f')}{perceptual}{stated}")
    return lines


def format_table(results: dict) -> str:
    """The printed table of an ``evaluate`` result: which world, then per horizon every image set's PSNR,
    SSIM, retrieval (coarse and hard) and sharpness ratio, the chance levels, and the paired differences
    (mean ± standard error [95 % interval]); then the rollouts per step."""
    lines = [world_line(results)]
    horizons = {key: r for key, r in results["one_shot"].items() if key.startswith("k")}
    for key, r in horizons.items():
        lines += _one_shot_lines(key, r, results["sampler"], results.get("official_sampler"))
    for key, r in horizons.items():
        lines += _extra_metric_lines(key, r)
    for metric, why in results.get("skipped_metrics", {}).items():
        lines.append(f"  {metric} skipped: {why}")
    sh = results["one_shot"].get("shuffled_actions")
    if sh:
        lines.append(f"  shuffled actions at k={sh['k']}: true nearer {100 * sh['true_nearer_fraction']:.1f}%, "
                     f"error ratio {sh['error_ratio']:.2f}x")
    for ro in results.get("rollouts", []):
        lines += _rollout_lines(ro)
    return "\n".join(lines)
