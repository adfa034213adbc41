"""CDiT cost on this CPU: parameters and ms per forward at batch 1 and 16 (one thread), JSON out.

    python bench/bench_cdit.py [--out bench/results/cdit.json]

Each figure is the best of several repeats after a warm-up, so a busy machine inflates it least.
The ratio column compares each config with CDiT-Ti/2 at the same batch, measured in the same run.
"""
from __future__ import annotations

import argparse
import sys
import platform
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # run from a checkout

from nwm.models.cdit import CDiT_models
from bench.costs import write_result  # noqa: E402


def time_forward(model, batch: int, latent: int, context: int, repeats: int = 5) -> float:
    x = torch.randn(batch, 4, latent, latent)
    x_cond = torch.randn(batch, context, 4, latent, latent)
    t, y, rel_t = torch.randint(0, 1000, (batch,)), torch.randn(batch, 3), torch.full((batch,), 1 / 128)
    with torch.inference_mode():
        model(x, t, y, x_cond, rel_t)
        best = float("inf")
        for _ in range(repeats):
            start = time.perf_counter()
            model(x, t, y, x_cond, rel_t)
            best = min(best, time.perf_counter() - start)
    return best * 1000


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="bench/results/cdit.json")
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    rows = []
    for name in ("CDiT-Ti/2", "CDiT-XS/2"):
        model = CDiT_models[name](context_size=4, input_size=16).eval()
        params = sum(p.numel() for p in model.parameters())
        for batch in (1, 16):
            rows.append({"model": name, "latent": "4x16x16", "context": 4, "batch": batch, "params": params,
                         "ms_per_forward": round(time_forward(model, batch, 16, 4), 2)})
    base = {r["batch"]: r["ms_per_forward"] for r in rows if r["model"] == "CDiT-Ti/2"}
    for r in rows:
        r["ratio_vs_Ti2"] = round(r["ms_per_forward"] / base[r["batch"]], 2)
        r["ms_per_sample"] = round(r["ms_per_forward"] / r["batch"], 2)
    result = {"threads": args.threads, "torch": torch.__version__, "machine": platform.machine(),
              "statistic": "best of 5 after warm-up", "results": rows}
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    write_result(args.out, result)
    for r in rows:
        print(f"{r['model']:10s} B={r['batch']:2d}  {r['params'] / 1e6:5.2f}M params  {r['ms_per_forward']:8.2f} ms/forward"
              f"  {r['ms_per_sample']:6.2f} ms/sample  x{r['ratio_vs_Ti2']}")


if __name__ == "__main__":
    main()
