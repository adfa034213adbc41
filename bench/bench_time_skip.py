"""Time skip (the paper's "+Time Skip", Eq. 2): the same 2 s of held-out motion imagined in 8, 4 or 2
predictions (skip 1, 2, 4), with its quality (PSNR/SSIM of every imagined frame and of the frame at 2 s,
against the truth, beside copy-last and mean-frame) and its cost (an 8-step rollout at batch 1 and a
rank-32 pool, both on the fast path), in one run.

    nice -n 19 python bench/bench_time_skip.py [--n 32] [--out docs/results/time_skip.json]

Quality is scored on the validation world (``--data``), never the test maps; the rollouts are the same at every
skip, so each skip's frame at 2 s is compared with skip 1's by a paired difference.
"""
from __future__ import annotations

import argparse
import os
import platform
import sys
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.costs import (add_world_args, context_of, drawn_path, MachineLoad,
                         median_seconds, scored_split_and_mean_frame, write_result)  # noqa: E402

SPAN_FRAMES = 8  # 2 s at 4 Hz
SKIPS = (1, 2, 4)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--n", type=int, default=32, help="held-out rollouts per setting")
    add_world_args(p, ROOT)
    p.add_argument("--out", default=str(ROOT / "docs" / "results" / "time_skip.json"))  # a choice record
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    from nwm.evaluate import EvalSettings, evaluate_rollouts
    from nwm.metrics.stats import paired_difference
    from nwm.planning import Energy, rank_policy_samples
    from nwm.planning.policy import load_policy
    from nwm.world_model import WorldModel
    test, mean_img = scored_split_and_mean_frame(args.data, args.train_data)
    load = MachineLoad()
    wm = WorldModel.from_shipped(device="cpu", compile=True, precision="auto")
    sampler = wm.sampler()
    wm.warm_up((1, 32, args.n), sampler)
    context = context_of(wm)
    goal = torch.zeros(1, 3, 64, 64)
    energy = Energy(wm, goal_image=goal[0], goal_latent=wm.encode(goal)[0])
    policy = load_policy(spacing=wm.spacing)(torch.zeros(1, 4, 3, 64, 64), goal)
    path = drawn_path()
    rows, at_2s = [], {}
    for skip in SKIPS:
        settings = EvalSettings(n_rollouts=args.n, rollout_steps=SPAN_FRAMES // skip, rollout_fps=4 // skip,
                                batch_size=args.n)
        scored = evaluate_rollouts(wm, test, mean_img, settings, "latent", progress=False)
        res, at_2s[skip] = scored["per_step"], scored["_book"].get("model", "psnr")[:, -1].numpy()
        mean = lambda v: round(sum(v) / len(v), 3)
        row = {"time_skip": skip, "predictions": SPAN_FRAMES // skip, "n": args.n,
               "psnr_at_2s": round(res["model_psnr"][-1], 3), "ssim_at_2s": round(res["model_ssim"][-1], 4),
               "copy_psnr_at_2s": round(res["copy_psnr"][-1], 3), "mean_psnr_at_2s": round(res["mean_psnr"][-1], 3),
               "psnr_mean_over_steps": mean(res["model_psnr"]),
               # the same rollouts at every skip: the paired difference of the frame at 2 s against skip 1
               "psnr_at_2s_vs_skip1": paired_difference(at_2s[skip], at_2s[SKIPS[0]]).as_json(),
               "rollout_8_frames_batch1_s": round(median_seconds(
                   lambda: wm.rollout(context, path, sampler, seed=0, time_skip=skip).frames(wm), repeats=3), 3),
               "rank_32_s": round(median_seconds(
                   lambda: rank_policy_samples(wm, context[0], policy, energy, n=32, sampler=sampler, time_skip=skip),
                   repeats=1, warmup=0), 2)}
        rows.append(row)
        print(row, flush=True)
    out = {"model": wm.name, "data": os.path.relpath(args.data, ROOT), "fast_path": True,
           "sampler": {"kind": sampler.kind, "steps": sampler.steps, "timestep_spacing": sampler.timestep_spacing},
           "threads": 1, "torch": torch.__version__, "machine": platform.machine(),
           "protocol": f"{args.n} held-out rollouts of {SPAN_FRAMES} frames (2 s) following the true motion, "
                       "latent feedback; the frame at 2 s is the last prediction at every skip",
           "rows": rows, "machine_load": load.stop()}
    print(f"wrote {write_result(args.out, out)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
