"""The denoiser's speed levers on this CPU, measured side by side: eager vs torch.compile (frozen weights),
fp32 vs bf16 autocast, per batch size; plus the compile time each graph costs and the thread count.

    nice -n 19 python bench/bench_levers.py [--batches 1 32 120] [--out bench/results/levers.json]

Model: the shipped default (else the untrained CDiT-Ti/2 of the same cost). One torch thread unless
--threads. The "best" column per batch is what WorldModel(precision="auto", compile=True) is tuned from.
"""
from __future__ import annotations

import argparse
import platform
import sys
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.costs import MachineLoad, cdit_flops, median_seconds, peak_gflops, write_result  # noqa: E402


def load_model():
    from nwm.checkpoints import MANIFEST, shipped_names
    from nwm.world_model import WorldModel
    if MANIFEST.is_file() and shipped_names():
        return WorldModel.from_shipped(device="cpu"), "shipped"
    from server.model_host import untrained_world_model
    return untrained_world_model(), "untrained (same architecture and cost as the shipped one)"


def forward_inputs(cdit, batch: int):
    c, h = cdit.in_channels, cdit.input_size
    g = torch.Generator().manual_seed(0)
    x = torch.randn(batch, c, h, h, generator=g)
    t = torch.randint(0, 1000, (batch,), generator=g)
    y, rel_t = torch.randn(batch, 3, generator=g), torch.full((batch,), 4 / 128)
    with torch.no_grad():
        tokens = cdit.embed_context(torch.randn(batch, cdit.context_size, c, h, h, generator=g))
    return x, t, y, tokens, rel_t


def measure(fn, inputs, bf16: bool, repeats: int) -> tuple[float, float]:
    """(seconds of the first call, median seconds per call after it)."""
    def call():
        with torch.no_grad(), torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
            fn(*inputs)
    start = time.perf_counter()
    call()
    first = time.perf_counter() - start
    return first, median_seconds(call, repeats=repeats, warmup=1)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default=str(ROOT / "bench" / "results" / "levers.json"))
    p.add_argument("--batches", type=int, nargs="+", default=[1, 32, 120])
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--no-compile", action="store_true", help="eager only (compiling costs about a minute a graph)")
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    load = MachineLoad()  # what else ran (load, hypervisor steal) is recorded with the figures
    wm, source = load_model()
    cdit = wm.cdit
    peak = {"fp32": round(peak_gflops(torch.float32), 1), "bf16": round(peak_gflops(torch.bfloat16), 1)}
    print(f"peak GEMM GFLOP/s at {args.threads} thread(s): {peak}", flush=True)
    rows = []
    for batch in args.batches:
        inputs = forward_inputs(cdit, batch)
        flops = cdit_flops(cdit, batch)
        repeats = 20 if batch == 1 else 5
        for compiled in ([False] if args.no_compile else [False, True]):
            for bf16 in (False, True):
                fn = cdit.forward_with_context
                if compiled:
                    torch._dynamo.reset()
                    fn = torch.compile(fn, dynamic=False, options={"freezing": True})
                first, per_call = measure(fn, inputs, bf16, repeats)
                mode = ("compile" if compiled else "eager") + ("+bf16" if bf16 else "+fp32")
                row = {"batch": batch, "mode": mode, "ms_per_forward": round(per_call * 1000, 2),
                       "ms_per_sample": round(per_call * 1000 / batch, 3),
                       "first_call_s": round(first, 2), "gflops": round(flops / per_call / 1e9, 1),
                       "floor_ms": round(flops / (peak["bf16" if bf16 else "fp32"] * 1e9) * 1000, 3)}
                rows.append(row)
                print(row, flush=True)
        torch._dynamo.reset()
    for batch in args.batches:
        mine = [r for r in rows if r["batch"] == batch]
        base = next(r for r in mine if r["mode"] == "eager+fp32")["ms_per_forward"]
        for r in mine:
            r["speedup_vs_eager_fp32"] = round(base / r["ms_per_forward"], 2)
    best = {b: min((r for r in rows if r["batch"] == b), key=lambda r: r["ms_per_forward"])["mode"]
            for b in args.batches}
    decode = {}
    for batch in (1, 32):
        z = torch.randn(batch, cdit.in_channels, cdit.input_size, cdit.input_size)
        decode[batch] = round(median_seconds(lambda: wm.decode(z), repeats=5) * 1000, 2)
    machine_load = load.stop()
    out = {"model": wm.name, "source": source, "threads": args.threads, "torch": torch.__version__,
           "machine": platform.machine(), "peak_gemm_gflops": peak, "statistic": "median after a warm-up call",
           "rows": rows, "fastest_mode_per_batch": best, "decode_ms_per_call": decode,
           "machine_load": machine_load,
           "note": "first_call_s of a compiled mode is its compile time (one graph per batch size)"}
    write_result(args.out, out)
    print(f"fastest per batch: {best}\nwrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
