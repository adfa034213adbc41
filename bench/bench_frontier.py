"""The sampler's quality/speed frontier for the shipped model, and the fast path against the official protocol.

For each sampler setting (DDIM at several step counts, DDPM respaced up to the official 250 steps; each
with the official leading timestep spacing and, a departure, the trailing one that starts from step 999):
one-shot prediction at k = 4 on the validation world (--data; never the test maps: PSNR, SSIM, coarse and hard
pose retrieval, the sharpness ratio) beside the cost of one imagined frame at batch 1 (denoising + decode, one
thread). The default is then chosen by a stated rule: the cheapest setting within 5 points of the best HARD
retrieval (which a blurred answer cannot win: the blur-oracle null scores ~36 % there, docs/experiments.md) and
within 0.5 dB of the best PSNR; each row's sharpness ratio says what the choice trades in crispness.
Last, the fast path (that setting, latent feedback, compiled denoiser, precision "auto") and the
official protocol (DDPM 250, decode -> re-encode feedback, eager fp32) each roll out the same 8 steps at
batch 1, in this run, and their one-shot quality is compared.

    nice -n 19 python bench/bench_frontier.py [--n 64] [--out docs/results/frontier.json] [--png docs/frontier.png]
"""
from __future__ import annotations

import argparse
import math
import os
import platform
import sys
from pathlib import Path

import cv2
import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.costs import (add_world_args, context_of, drawn_path, MachineLoad,
                         median_seconds, scored_split_and_mean_frame, timed, write_result)  # noqa: E402

SETTINGS = ([("ddim", s, "leading") for s in (2, 4, 5, 8, 10, 20, 50)]
            + [("ddim", s, "trailing") for s in (2, 3, 4, 8, 10, 20)]
            + [("ddpm", s, "leading") for s in (25, 100, 250)] + [("ddpm", 25, "trailing")])
OFFICIAL = ("ddpm", 250, "leading")
PSNR_TOLERANCE_DB, HARD_RETRIEVAL_TOLERANCE = 0.5, 0.05
SERIES_COLOURS = {("ddim", "leading"): (180, 119, 31), ("ddim", "trailing"): (14, 127, 255),  # BGR
                  ("ddpm", "leading"): (40, 39, 214), ("ddpm", "trailing"): (189, 103, 148)}


def one_shot_quality(wm, split, mean_img, retrieval, kind: str, steps: int, spacing: str, n: int) -> dict:
    from nwm.evaluate import EvalSettings, evaluate_one_shot
    settings = EvalSettings(horizons=(4,), shuffle_horizon=-1, n_one_shot=n, sampler=kind, steps=steps,
                            timestep_spacing=spacing, batch_size=n)
    k4 = evaluate_one_shot(wm, split, mean_img, settings, retrieval, progress=False)["k4"]
    return {"psnr": round(k4["model_psnr"], 3), "ssim": round(k4["model_ssim"], 4),
            "retrieval": round(k4["model_hit"], 4), "hard_retrieval": round(k4["model_hard_hit"], 4),
            "sharpness": round(k4["model_sharpness"], 3), "n": k4["n"]}


def frame_ms(wm, kind: str, steps: int, spacing: str, repeats: int = 3) -> float:
    """One imagined frame at batch 1: denoising from noise + decode; the best of ``repeats`` calls after a
    warm-up (the least disturbed by whatever else runs on the machine)."""
    context = context_of(wm)
    sampler = wm.sampler(kind, steps, timestep_spacing=spacing)
    call = lambda: wm.decode(wm.predict(context, torch.tensor([[0.25, 0.0, 0.0]]), 1, sampler, seed=0))
    call()
    return min(timed(call) for _ in range(repeats)) * 1000


def rollout_seconds(wm, kind: str, steps: int, spacing: str, feedback: str, repeats: int = 1) -> float:
    """One 8-step rollout at batch 1, decoded; with ``repeats`` > 1 the median after a warm-up call (so that a
    compiled model's graphs for the rollout's batch sizes are built before the clock starts)."""
    context = context_of(wm)
    path = drawn_path()
    sampler = wm.sampler(kind, steps, timestep_spacing=spacing)
    call = lambda: wm.rollout(context, path, sampler, seed=0, feedback=feedback).frames(wm)
    return median_seconds(call, repeats=repeats) if repeats > 1 else timed(call)


def choose_default(rows) -> dict:
    best_psnr = max(r["psnr"] for r in rows)
    best_hard = max(r["hard_retrieval"] for r in rows)
    ok = [r for r in rows if r["psnr"] >= best_psnr - PSNR_TOLERANCE_DB
          and r["hard_retrieval"] >= best_hard - HARD_RETRIEVAL_TOLERANCE]
    return min(ok, key=lambda r: r["frame_ms_batch1"])


RULE = (f"the cheapest setting within {100 * HARD_RETRIEVAL_TOLERANCE:.0f} points of the best hard retrieval and "
        f"{PSNR_TOLERANCE_DB} dB of the best PSNR")


def plot(rows, chosen, fast, path) -> Path:
    """Three panels (PSNR, SSIM, retrieval) against ms per frame, log-scaled x; drawn with OpenCV."""
    panel_w, h, margin = 380, 360, 60
    img = np.full((h, 3 * panel_w, 3), 255, np.uint8)
    ms = np.array([r["frame_ms_batch1"] for r in rows] + [fast["frame_ms_batch1"]])
    x0, x1 = math.log10(ms.min()) - 0.1, math.log10(ms.max()) + 0.1
    font = cv2.FONT_HERSHEY_SIMPLEX
    for p, (key, label) in enumerate((("psnr", "PSNR dB"), ("ssim", "SSIM"), ("retrieval", "pose retrieval"))):
        ox = p * panel_w
        vals = np.array([r[key] for r in rows] + [fast[key]])
        y0, y1 = vals.min(), vals.max()
        pad = max((y1 - y0) * 0.15, 1e-3)
        y0, y1 = y0 - pad, y1 + pad
        to_px = lambda m, v: (int(ox + margin + (math.log10(m) - x0) / (x1 - x0) * (panel_w - margin - 15)),
                              int(h - margin - (v - y0) / (y1 - y0) * (h - 2 * margin)))
        cv2.rectangle(img, (ox + margin, margin), (ox + panel_w - 15, h - margin), (0, 0, 0), 1)
        for group, colour in SERIES_COLOURS.items():
            series = [r for r in rows if (r["sampler"], r["timestep_spacing"]) == group]
            pts = [to_px(r["frame_ms_batch1"], r[key]) for r in series]
            cv2.polylines(img, [np.array(pts, np.int32)], False, colour, 1, cv2.LINE_AA)
            for r, pt in zip(series, pts):
                cv2.circle(img, pt, 4, colour, -1, cv2.LINE_AA)
                cv2.putText(img, str(r["steps"]), (pt[0] + 4, pt[1] - 5), font, 0.35, colour, 1, cv2.LINE_AA)
        star = to_px(fast["frame_ms_batch1"], fast[key])
        cv2.drawMarker(img, star, (44, 160, 44), cv2.MARKER_STAR, 14, 2)
        ring = to_px(chosen["frame_ms_batch1"], chosen[key])
        cv2.circle(img, ring, 8, (0, 0, 0), 1, cv2.LINE_AA)
        cv2.putText(img, label, (ox + margin, margin - 10), font, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
        for frac in (0.0, 0.5, 1.0):
            v = y0 + frac * (y1 - y0)
            cv2.putText(img, f"{v:.3g}", (ox + 5, int(h - margin - frac * (h - 2 * margin))), font, 0.38, (0, 0, 0), 1)
            m = 10 ** (x0 + frac * (x1 - x0))
            cv2.putText(img, f"{m:.0f}", (int(ox + margin + frac * (panel_w - margin - 15)) - 12, h - margin + 16),
                        font, 0.38, (0, 0, 0), 1)
        cv2.putText(img, "ms per frame, batch 1 (log)", (ox + margin + 40, h - 12), font, 0.42, (0, 0, 0), 1)
    cv2.putText(img, "DDIM blue (leading) / orange (trailing), DDPM red / purple (labels: steps); ring: chosen "
                "default; green star: fast path (default + compile + precision auto)", (10, 20), font, 0.4, (0, 0, 0), 1)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), img)
    return path


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--n", type=int, default=64, help="held-out one-shot examples per setting")
    add_world_args(p, ROOT)
    p.add_argument("--out", default=str(ROOT / "docs" / "results" / "frontier.json"))  # a choice record
    p.add_argument("--png", default=str(ROOT / "docs" / "frontier.png"))
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    from nwm.evaluation.oracle import Oracle
    from nwm.world_model import WorldModel
    test, mean_img = scored_split_and_mean_frame(args.data, args.train_data)
    retrieval = Oracle(args.data, 64)
    load = MachineLoad()
    eager = WorldModel.from_shipped(device="cpu")
    rows = []
    for kind, steps, spacing in SETTINGS:
        row = {"sampler": kind, "steps": steps, "timestep_spacing": spacing,
               "frame_ms_batch1": round(frame_ms(eager, kind, steps, spacing), 1)}
        row.update(one_shot_quality(eager, test, mean_img, retrieval, kind, steps, spacing, args.n))
        rows.append(row)
        print(row, flush=True)
    chosen = choose_default(rows)
    print("chosen default:", chosen, flush=True)

    fast = WorldModel.from_shipped(device="cpu", compile=True, precision="auto")
    kind, steps, spacing = setting = (chosen["sampler"], chosen["steps"], chosen["timestep_spacing"])
    warm = fast.warm_up((1, args.n), fast.sampler(kind, steps, timestep_spacing=spacing))
    fast_row = {"sampler": kind, "steps": steps, "timestep_spacing": spacing, "compile": True,
                "precision": "auto", "compile_warm_up_s": warm, "frame_ms_batch1": round(frame_ms(fast, *setting), 1)}
    fast_row.update(one_shot_quality(fast, test, mean_img, retrieval, *setting, args.n))
    official = next(r for r in rows if (r["sampler"], r["steps"], r["timestep_spacing"]) == OFFICIAL)
    fast_s = rollout_seconds(fast, *setting, "latent", repeats=3)
    official_s = rollout_seconds(eager, *OFFICIAL, "decode")  # eager: nothing to build; ~50 s a call
    comparison = {
        "rollout_8_batch1_s": {"fast_path": round(fast_s, 3), "official_protocol": round(official_s, 2)},
        "speedup": round(official_s / fast_s, 1),
        "psnr_delta_db": round(fast_row["psnr"] - official["psnr"], 3),
        "retrieval_delta_points": round(100 * (fast_row["retrieval"] - official["retrieval"]), 1),
        "hard_retrieval_delta_points": round(100 * (fast_row["hard_retrieval"] - official["hard_retrieval"]), 1),
        "sharpness_delta": round(fast_row["sharpness"] - official["sharpness"], 3),
        "targets": {"speedup": ">= 20", "psnr_delta_db": ">= -0.5", "hard_retrieval_delta_points": ">= -5"},
    }
    machine_load = load.stop()
    print("fast path:", fast_row, "\nvs official:", comparison, flush=True)
    out = {"model": eager.name, "data": os.path.relpath(args.data, ROOT), "threads": 1, "torch": torch.__version__, "machine": platform.machine(),
           "machine_load": machine_load, "protocol": f"one-shot k=4, n={args.n} held-out examples, seed 0",
           "rule": RULE, "rows": rows, "chosen": chosen, "fast_path": fast_row,
           "official_protocol": {"feedback": "decode", "compile": False, "precision": "fp32", **official},
           "fast_vs_official": comparison}
    write_result(args.out, out)
    print(f"wrote {args.out} and {plot(rows, chosen, fast_row, args.png)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
