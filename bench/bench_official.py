"""The official sizes on this CPU: CDiT-B/2, L/2 and XL/2 at 224x224 on diffusers' SD-VAE, fp32 and auto.

    nice -n 10 python bench/bench_official.py [--models CDiT-B/2 CDiT-L/2 CDiT-XL/2] [--measure-under 75]
                                              [--threads 1] [--out bench/results/official.json]

Random weights of the official layout (``nwm.official``: stabilityai/sd-vae-ft-ema's config saved with
save_pretrained and loaded back through ``SDVAE``, a CDiT of the official build), which cost what trained ones do.
Each model runs in a process of its own, so that its peak memory (RSS) is its own.

First the unit costs: one denoiser forward at batch 1 and at 16, in fp32 and in bf16 autocast, and one SD-VAE
encode and decode of a frame in each. From them "auto" takes the choices that ``precision="auto"`` makes (bf16 where
a forward measures ``CHOOSE_SPEEDUP`` faster; batch 1's choice for the buckets up to 8, batch 16's for 16), handed to
the model instead of its own timing, which would cost minutes at these sizes. Then the workloads, each estimated
from the unit costs and also measured end to end through ``WorldModel`` when the estimate is under --measure-under
seconds (a longer one stays an estimate, ``"measured_s": null``; the measured ones show how good estimates are):

- ``frame_ddim2``: one predicted frame, decoded (the explorer's default sampler);
- ``frame_ddpm250``: the same at the official 250 DDPM steps;
- ``rollout8``: an 8-frame rollout at DDIM 2, every frame decoded for display;
- ``rank16_skip8``: 16 candidates at time skip 8 (one prediction each, energies in latent space), the context and
  goal encoded, the best decoded;
- ``cem_step``: one CEM iteration at the official population (N 120), time skip 8, DDIM 2, one repeat;
- ``cem_step_official``: the official planning protocol's iteration: N 120, R 3, 8 predictions of one frame each
  at DDPM 250 (estimate only: days here).
"""
from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # run from a checkout

from bench.costs import MachineLoad, timed, write_result  # noqa: E402

MODELS = ("CDiT-B/2", "CDiT-L/2", "CDiT-XL/2")
RANK_N, CEM_N, CEM_REPEATS, PLAN_SKIP = 16, 120, 3, 8
UNIT_BATCHES = (1, 16)


def forward_seconds(cdit, batch: int, bf16: bool) -> float:
    """One denoiser forward at ``batch`` as ``WorldModel`` runs it (context embedded beforehand, bf16 under
    autocast), after one at batch 1 has warmed the kernels (a second call at 16 would cost a minute at XL)."""
    c, h = cdit.in_channels, cdit.input_size
    x, t = torch.zeros(batch, c, h, h), torch.zeros(batch, dtype=torch.long)
    y, rel_t = torch.zeros(batch, 3), torch.zeros(batch)
    with torch.no_grad(), torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
        tokens = cdit.embed_context(torch.zeros(batch, cdit.context_size, c, h, h))
        return timed(lambda: cdit.forward_with_context(x, t, y, tokens, rel_t))


def unit_costs(wm, repeats: int) -> dict:
    """Seconds of a forward at each UNIT_BATCHES size and of a frame's encode and decode, fp32 and bf16."""
    units = {}
    image = torch.zeros(1, 3, 224, 224)
    for name, bf16 in (("fp32", False), ("bf16", True)):
        forward_seconds(wm.cdit, 1, bf16)   # warm-up
        row = {f"forward_b{b}": min(forward_seconds(wm.cdit, b, bf16) for _ in range(repeats if b == 1 else 1))
               for b in UNIT_BATCHES}
        with torch.no_grad(), torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
            latent = wm.autoencoder.encode(image)
            row["encode"] = min(timed(lambda: wm.autoencoder.encode(image)) for _ in range(repeats))
            row["decode"] = min(timed(lambda: wm.autoencoder.decode(latent)) for _ in range(repeats))
        units[name] = {k: round(v, 3) for k, v in row.items()}
        print(json.dumps({"units": name, **units[name]}), flush=True)
    return units


def auto_choices(units: dict) -> dict[int, bool]:
    """The buckets ``precision="auto"`` would fill from these forwards: batch 1's choice up to 8, 16's at 16."""
    from nwm.precision import CHOOSE_SPEEDUP
    faster = {b: units["fp32"][f"forward_b{b}"] / units["bf16"][f"forward_b{b}"] >= CHOOSE_SPEEDUP
              for b in UNIT_BATCHES}
    return {1: faster[1], 2: faster[1], 4: faster[1], 8: faster[1], 16: faster[16]}


def estimates(unit: dict) -> dict:
    """Seconds of each workload from one precision's unit costs; a batch over 16 costs 16's per sample (the
    throughput is flat beyond it on this CPU)."""
    f1, f16, enc, dec = unit["forward_b1"], unit["forward_b16"], unit["encode"], unit["decode"]
    per_sample = f16 / 16
    plan = 5 * enc + dec      # the 4 context frames and the goal encoded, the best decoded
    return {"frame_ddim2": 2 * f1 + dec, "frame_ddpm250": 250 * f1 + dec, "rollout8": 8 * (2 * f1 + dec),
            "rank16_skip8": 2 * f16 + plan, "cem_step": 2 * per_sample * CEM_N + plan,
            "cem_step_official": 250 * 8 * CEM_REPEATS * per_sample * CEM_N + plan}


def workloads(wm) -> dict:
    """The workloads of the module docstring, end to end through the facade (a zero context: the cost does not
    depend on it)."""
    c, h = wm.cdit.in_channels, wm.cdit.input_size
    context = lambda n: torch.zeros(n, wm.context_size, c, h, h)
    path = torch.tensor([[0.25, 0.0, 0.0]] * 8)
    ddim2, ddpm250 = wm.sampler("ddim", 2), wm.sampler("ddpm", 250)

    def plan(n: int):
        images = torch.zeros(5, 3, 224, 224)
        wm.encode(images)
        out = wm.rollout(context(n), path.expand(n, -1, -1), ddim2, seed=0, time_skip=PLAN_SKIP)
        wm.decode(out.latents[:1, -1])
    return {"frame_ddim2": lambda: wm.decode(wm.predict(context(1), path[:1], 1, ddim2, seed=0)),
            "frame_ddpm250": lambda: wm.decode(wm.predict(context(1), path[:1], 1, ddpm250, seed=0)),
            "rollout8": lambda: wm.rollout(context(1), path[None], ddim2, seed=0).frames(wm),
            "rank16_skip8": lambda: plan(RANK_N), "cem_step": lambda: plan(CEM_N), "cem_step_official": None}


def run_precision(wm, units: dict, precision: str, choices: dict, measure_under: float) -> dict:
    """Every workload in one precision ("fp32", or "auto" with ``choices``): estimate, and measurement if cheap."""
    unit = units["fp32"] if precision == "fp32" else {
        k: units["bf16" if choices[1 if k != "forward_b16" else 16] else "fp32"][k] for k in units["fp32"]}
    wm.set_speed(precision=precision, bf16_by_bucket=choices if precision == "auto" else None)
    rows = {}
    for name, run in workloads(wm).items():
        estimate = estimates(unit)[name]
        measured = round(timed(run), 2) if run is not None and estimate <= measure_under else None
        rows[name] = {"estimate_s": round(estimate, 1), "measured_s": measured}
        print(json.dumps({"precision": precision, "workload": name, **rows[name]}), flush=True)
    return rows


def run_model(model: str, sd_vae: str, repeats: int, measure_under: float) -> dict:
    """One model's figures (in a process of its own)."""
    from nwm.models.autoencoder import SDVAE
    from nwm.official import random_cdit
    from nwm.world_model import WorldModel
    start = time.perf_counter()
    wm = WorldModel(random_cdit(model), SDVAE(sd_vae), device="cpu", name=model)
    built = time.perf_counter() - start
    units = unit_costs(wm, repeats)
    choices = auto_choices(units)
    result = {"model": model, "cdit_params": sum(p.numel() for p in wm.cdit.parameters()),
              "vae_params": sum(p.numel() for p in wm.autoencoder.parameters()), "build_s": round(built, 1),
              "units_s": units, "auto_bf16_by_bucket": {str(b): v for b, v in choices.items()}}
    result["workloads"] = {p: run_precision(wm, units, p, choices, measure_under) for p in ("fp32", "auto")}
    result["peak_rss_gib"] = round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2 ** 20, 2)
    return result


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--models", nargs="+", default=list(MODELS))
    p.add_argument("--measure-under", type=float, default=75.0, metavar="S",
                   help="measure a workload whose estimate is under S seconds; estimate the rest")
    p.add_argument("--repeats", type=int, default=2, help="batch-1 unit timings (the best is kept)")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--out", default=str(ROOT / "bench" / "results" / "official.json"))
    p.add_argument("--worker", default=None, help=argparse.SUPPRESS)
    p.add_argument("--sd-vae", default=None, help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    if args.worker:   # one model: print its figures for the parent
        print("RESULT " + json.dumps(run_model(args.worker, args.sd_vae, args.repeats, args.measure_under)))
        return 0
    from nwm.official import write_random_sd_vae
    load, start = MachineLoad(), time.perf_counter()
    models = []
    with tempfile.TemporaryDirectory() as tmp:
        vae = write_random_sd_vae(Path(tmp) / "sd-vae-ft-ema")
        for model in args.models:
            cmd = [sys.executable, __file__, "--worker", model, "--sd-vae", str(vae), "--repeats", str(args.repeats),
                   "--measure-under", str(args.measure_under), "--threads", str(args.threads)]
            worker = subprocess.run(cmd, capture_output=True, text=True)
            if worker.returncode:
                raise SystemExit(f"{model}: {worker.stderr[-2000:]}")
            models.append(json.loads(next(l for l in worker.stdout.splitlines() if l.startswith("RESULT "))[7:]))
            print(f"{model}: done after {time.perf_counter() - start:.0f} s", flush=True)
    result = {"what": __doc__.split("\n\n")[0], "command": " ".join(sys.argv),
              "settings": {"image_size": 224, "context": 4, "measure_under_s": args.measure_under,
                           "repeats": args.repeats, "threads": args.threads, "rank_n": RANK_N, "cem_n": CEM_N,
                           "cem_repeats_official": CEM_REPEATS, "plan_time_skip": PLAN_SKIP},
              "notes": ["measured_s null: the estimate from the unit costs alone (measuring would take longer than "
                        "measure_under_s)", "auto: the choices precision auto makes, from the unit forwards"],
              "models": models, "total_s": round(time.perf_counter() - start), "machine_load": load.stop()}
    print(f"wrote {write_result(args.out, result)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
