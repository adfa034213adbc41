"""Precision "auto" against fp32 and bf16, per batch size, on this CPU as it is and with bf16 emulated.

    nice -n 19 python bench/bench_precision.py [--batches 1 16 120] [--compile] [--out bench/results/precision.json]

One prediction of the shipped model (DDIM 2, the explorer's default sampler) per call, one torch thread.
Each batch size is timed in fp32, auto and bf16, interleaved, the median of --repeats calls after a warm-up
(auto's one-off timing of a forward per batch bucket happens in that warm-up and is reported apart).
The "emulated" row runs the same in a subprocess with ONEDNN_MAX_CPU_ISA=AVX2, which keeps oneDNN off the
CPU's native bf16 instructions: that is how a CPU without avx512_bf16/AMX runs bf16 (20-50x slower).
Bar (issue 22): auto is never more than 10 % slower than fp32 at any batch size, in either row.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # run from a checkout

from bench.costs import MachineLoad, context_of, write_result  # noqa: E402

EMULATED_ENV = {"ONEDNN_MAX_CPU_ISA": "AVX2"}


def measure(batches: list[int], repeats: int, compile: bool) -> dict:
    """Seconds per prediction at each batch size for fp32, auto and bf16 (this process's oneDNN ISA)."""
    from nwm.world_model import WorldModel
    models = {p: WorldModel.from_shipped(device="cpu", precision=p, compile=compile) for p in ("fp32", "auto", "bf16")}
    sampler = models["fp32"].sampler("ddim", 2)
    rows = []
    for batch in batches:
        context, deltas = context_of(models["fp32"], batch), torch.tensor([[1.0, 0.0, 0.0]]).repeat(batch, 1)
        call = lambda wm: wm.predict(context, deltas, 4, sampler, seed=0)
        warm = {}
        for name, wm in models.items():
            start = time.perf_counter()
            call(wm)
            warm[name] = time.perf_counter() - start
        times = {name: [] for name in models}
        for _ in range(repeats):  # interleaved, so a busy moment slows every precision alike
            for name, wm in models.items():
                start = time.perf_counter()
                call(wm)
                times[name].append(time.perf_counter() - start)
        median = {name: sorted(ts)[len(ts) // 2] for name, ts in times.items()}
        rows.append({"batch": batch, **{f"{n}_s": round(s, 4) for n, s in median.items()},
                     "auto_chose_bf16": models["auto"].uses_bf16(batch),
                     "auto_over_fp32": round(median["auto"] / median["fp32"], 3),
                     "bf16_over_fp32": round(median["bf16"] / median["fp32"], 3),
                     "auto_first_call_extra_s": round(warm["auto"] - warm["fp32"], 3)})
        print(json.dumps(rows[-1]), flush=True)
    return {"rows": rows, "probe": models["auto"].precision_choices()["probe"],
            "worst_auto_over_fp32": max(r["auto_over_fp32"] for r in rows)}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default=str(ROOT / "bench" / "results" / "precision.json"))
    p.add_argument("--batches", type=int, nargs="+", default=[1, 16, 120])
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--compile", action="store_true", help="compiled denoisers (one graph per batch and precision)")
    p.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    if args.worker:  # the emulated row: print this process's figures for the parent
        print("RESULT " + json.dumps(measure(args.batches, args.repeats, args.compile)))
        return 0
    load = MachineLoad()
    native = measure(args.batches, args.repeats, args.compile)
    cmd = [sys.executable, __file__, "--worker", "--repeats", str(args.repeats), "--batches",
           *map(str, args.batches)] + (["--compile"] if args.compile else [])
    worker = subprocess.run(cmd, env={**os.environ, **EMULATED_ENV}, capture_output=True, text=True, check=True)
    emulated = json.loads(next(l for l in worker.stdout.splitlines() if l.startswith("RESULT "))[7:])
    out = {"what": "seconds per DDIM-2 prediction of the shipped model, median of interleaved calls",
           "threads": 1, "compile": args.compile, "repeats": args.repeats,
           "native": native, "emulated_bf16": {"env": EMULATED_ENV, **emulated},
           "bar_auto_within_10pct_of_fp32": max(native["worst_auto_over_fp32"], emulated["worst_auto_over_fp32"]) <= 1.10,
           "machine_load": load.stop()}
    print(f"wrote {write_result(args.out, out)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
