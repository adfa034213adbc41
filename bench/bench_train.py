"""World-model training step cost on this CPU: fp32 vs bf16 autocast, one thread, JSON out.

    python bench/bench_train.py [--model CDiT-Ti/2] [--batch 32] [--out bench/results/train_step.json]

Same model, same batch, same run; the ratio is fp32 time / bf16 time (>1: bf16 is faster).
"""
from __future__ import annotations

import argparse
import sys
import json
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # run from a checkout

from nwm.diffusion import create_diffusion
from nwm.models.cdit import CDiT_models
from bench.costs import write_result  # noqa: E402


def step_seconds(model, diffusion, batch, bf16: bool, repeats: int) -> float:
    opt = torch.optim.AdamW(model.parameters(), lr=1e-4)
    x, x_cond = torch.randn(batch, 4, 16, 16), torch.randn(batch, 4, 4, 16, 16)
    y, rel_t = torch.randn(batch, 3), torch.rand(batch) / 16

    def model_fn(xt, t, **kw):
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
            return model(xt, t, **kw).float()
    times = []
    for i in range(repeats + 1):
        start = time.perf_counter()
        t = torch.randint(0, 1000, (batch,))
        loss = diffusion.training_losses(model_fn, x, t, dict(y=y, x_cond=x_cond, rel_t=rel_t))["loss"].mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        if i:  # the first step is a warm-up
            times.append(time.perf_counter() - start)
    return min(times)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", default="CDiT-Ti/2")
    parser.add_argument("--batch", type=int, default=32)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--out", default="bench/results/train_step.json")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    model = CDiT_models[args.model](context_size=4, input_size=16)
    diffusion = create_diffusion("", predict_v=True)
    fp32 = step_seconds(model, diffusion, args.batch, False, args.repeats)
    bf16 = step_seconds(model, diffusion, args.batch, True, args.repeats)
    result = {"model": args.model, "batch": args.batch, "threads": 1, "statistic": "best step after warm-up",
              "fp32_s_per_step": round(fp32, 3), "bf16_s_per_step": round(bf16, 3), "bf16_speedup": round(fp32 / bf16, 2)}
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    write_result(args.out, result)
    print(json.dumps(result))


if __name__ == "__main__":
    main()
