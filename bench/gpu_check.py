"""The GPU check: CDiT-XL/2 at 224x224 on diffusers' SD-VAE, on CUDA, in at most 8 minutes, as one JSON.

    python bench/gpu_check.py --out "$OUT/gpu_check.json"        # on a GPU machine (about 7 min)
    python bench/gpu_check.py --tiny --out /tmp/gpu_check.json   # anywhere: a tiny size on the CPU, in seconds

It needs torch and the `official` extra (diffusers); on a machine that can fetch nothing, carry diffusers' wheel
(``pip download diffusers==0.43.0 importlib_metadata --no-deps -d wheels``) and ``pip install --no-deps`` it there.

Random weights of the official layout (``nwm.official``: the SD-VAE's config saved with save_pretrained and loaded
back through ``SDVAE``, a CDiT of the official build), which cost what trained ones do. Four configurations: eager
and CUDA graphs (``WorldModel(compile=True)``, which on CUDA is torch.compile's reduce-overhead mode), each in fp32
and bf16. In each, the steps, cheapest first:

- ``drive_step``: one prediction at DDIM 2 from a 4-frame window, decoded (live drive's work);
- ``rollout16_ddim2``: a 16-step rollout at batch 1, every frame decoded;
- ``rollout16_ddpm250``: the same at the official protocol (DDPM 250), beside the paper's Table 5: 30.3 s per
  16-step trajectory on an RTX 6000 Ada (while ranking 32);
- ``rank32``: 32 candidates of 16 steps at DDIM 2, the context and goal encoded, the best decoded; with its
  per-trajectory cost at DDPM 250 extrapolated (x125) beside Table 5;
- ``cem_official``: one CEM iteration at the official settings, N 120 candidates x R 3 repeats in one batch, each
  8 one-frame predictions, at DDIM 2 (x125 for DDPM 250, an estimate);

and the peak memory of each configuration. A step that meets new batch sizes runs once untimed first where that
builds graphs (and the first step everywhere), its ``warm_up_s``: the timed call is the steady state, the warm-up
what a first click costs. A step runs only while the time left (--budget-s) holds its estimate
from the steps before it, and is cut off when it outruns what is left; a skipped, cut or failed step says why.
The JSON is rewritten after every step, so a run killed from outside still leaves what it measured.
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import signal
import sys
import tempfile
import time
import traceback
from dataclasses import asdict, dataclass
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # run from a checkout

TABLE5_S_PER_TRAJECTORY = 30.3   # the paper's Table 5: CDiT-XL, DDPM 250, 16 steps, RTX 6000 Ada
DDIM_TO_DDPM250 = 125            # denoiser passes of DDPM 250 over DDIM 2's


@dataclass(frozen=True)
class Sizes:
    model: str
    vae: dict | None          # the SD-VAE config (None: stabilityai/sd-vae-ft-ema's)
    rollout_steps: int = 16
    ddpm_steps: int = 250
    rank_n: int = 32
    cem_n: int = 120
    cem_repeats: int = 3
    cem_predictions: int = 8


FULL = Sizes("CDiT-XL/2", None)
# The same code paths at a size a CPU runs in seconds: the SD-VAE's four levels (so 224 -> 28x28, as SDVAE
# expects) at 8 channels each, the smallest CDiT, and a few candidates.
TINY_VAE = {"in_channels": 3, "out_channels": 3, "latent_channels": 4, "act_fn": "silu", "layers_per_block": 1,
            "norm_num_groups": 4, "sample_size": 224, "block_out_channels": [8, 8, 8, 8],
            "down_block_types": ["DownEncoderBlock2D"] * 4, "up_block_types": ["UpDecoderBlock2D"] * 4}
TINY = Sizes("CDiT-Ti/2", TINY_VAE, rollout_steps=4, ddpm_steps=5, rank_n=4, cem_n=3, cem_repeats=2,
             cem_predictions=2)
CONFIGS = (("eager", "bf16"), ("graphs", "bf16"), ("eager", "fp32"), ("graphs", "fp32"))


class OutOfTime(Exception):
    pass


class Check:
    """The run: its sizes, its deadline, and the JSON it keeps rewriting."""

    def __init__(self, sizes: Sizes, device: str, budget_s: float, out: Path):
        self.sizes, self.device, self.out = sizes, device, out
        self.deadline = time.monotonic() + budget_s
        self.result = {"what": __doc__.splitlines()[0], "command": " ".join(sys.argv), "sizes": asdict(sizes),
                       "budget_s": budget_s, "table5_s_per_trajectory": TABLE5_S_PER_TRAJECTORY,
                       "machine": machine(device), "configs": {}}

    def left(self) -> float:
        return self.deadline - time.monotonic()

    def save(self) -> None:
        from nwm.fileio import atomic_write_bytes
        self.out.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_bytes(self.out, json.dumps(self.result, indent=1).encode())

    def seconds(self, fn) -> float:
        """Seconds of ``fn()``, the device synchronised around it, cut off (OutOfTime) when the budget runs out."""
        def out_of_time(*_):
            raise OutOfTime(f"cut off: the budget ran out after {time.monotonic() - start:.0f} s")
        left = self.left()
        if left < 1:
            raise OutOfTime("no time left")
        previous = signal.signal(signal.SIGALRM, out_of_time)
        signal.setitimer(signal.ITIMER_REAL, left)
        self.sync()
        start = time.monotonic()
        try:
            fn()
            self.sync()
            return round(time.monotonic() - start, 3)
        finally:
            signal.setitimer(signal.ITIMER_REAL, 0)
            signal.signal(signal.SIGALRM, previous)

    def sync(self) -> None:
        if self.device == "cuda":
            torch.cuda.synchronize()


def machine(device: str) -> dict:
    from nwm.precision import machine_json
    info = {**machine_json(), "device": device}
    if device == "cuda":
        info.update(gpu=torch.cuda.get_device_name(0), cuda=torch.version.cuda,
                    tf32_matmul=torch.backends.cuda.matmul.allow_tf32)
    return info


def steps(check: Check, wm) -> list:
    """(name, estimate from the figures so far or None, the call, what to add to its row, whether it meets batch
    sizes no step before it did) for each step."""
    s = check.sizes
    c, h = wm.cdit.in_channels, wm.cdit.input_size
    context = lambda n: torch.zeros(n, wm.context_size, c, h, h, device=wm.device)
    path = lambda n, t: torch.tensor([[0.25, 0.0, 0.05]]).repeat(n, t, 1)
    ddim2, ddpm = wm.sampler("ddim", 2), wm.sampler("ddpm", s.ddpm_steps)

    def plan(n: int, predictions: int):
        wm.encode(torch.zeros(wm.context_size + 1, 3, 224, 224))   # the start's window and the goal
        out = wm.rollout(context(n), path(n, predictions), ddim2, seed=0)
        wm.decode(out.latents[:1, -1])
    rollout = lambda sampler: wm.rollout(context(1), path(1, s.rollout_steps), sampler, seed=0).frames(wm)
    drive = lambda: wm.decode(wm.predict(context(1), path(1, 1)[:, 0], 1, ddim2, seed=0))
    ddpm_factor = s.ddpm_steps / 2
    per_trajectory = lambda row: {"per_trajectory_ddpm250_estimate_s": round(
        row["seconds"] / s.rank_n * DDIM_TO_DDPM250, 2)}
    return [
        ("drive_step", None, drive, lambda row: {}, True),
        ("rollout16_ddim2", lambda f: f["drive_step"] * s.rollout_steps, lambda: rollout(ddim2), lambda row: {},
         True),
        ("rollout16_ddpm250", lambda f: f["rollout16_ddim2"] * ddpm_factor, lambda: rollout(ddpm),
         lambda row: {"table5_s": TABLE5_S_PER_TRAJECTORY}, False),
        ("rank32", lambda f: f["rollout16_ddim2"] * s.rank_n / 4, lambda: plan(s.rank_n, s.rollout_steps),
         per_trajectory, True),
        ("cem_official", lambda f: f["rollout16_ddim2"] * s.cem_n * s.cem_repeats * s.cem_predictions
         / (4 * s.rollout_steps), lambda: plan(s.cem_n * s.cem_repeats, s.cem_predictions),
         lambda row: {"ddpm250_estimate_s": round(row["seconds"] * DDIM_TO_DDPM250, 1)}, True),
    ]


def run_config(check: Check, cdit, vae, key: str, graphs: bool, precision: str) -> None:
    """Every step of one configuration that the budget allows, into ``check.result["configs"][key]``."""
    from nwm.world_model import WorldModel
    rows = check.result["configs"].setdefault(key, {})
    if graphs and check.device != "cuda":
        rows["skipped"] = "CUDA graphs need a CUDA device"
        return
    if check.device == "cuda":
        torch.cuda.reset_peak_memory_stats()
    wm = WorldModel(cdit, vae, device=check.device, precision=precision, compile=graphs)
    figures = {}
    for name, estimate, call, extra, new_shapes in steps(check, wm):
        expected = estimate(figures) if estimate else None
        warm = new_shapes and (graphs or not figures)
        try:
            if expected is not None and expected * (1 + warm) > check.left():
                rows[name] = {"skipped": f"estimated {expected * (1 + warm):.0f} s, {check.left():.0f} s left"}
                continue
            row = {"warm_up_s": check.seconds(call)} if warm else {}
            row.update(seconds=check.seconds(call), estimate_s=None if expected is None else round(expected, 1))
            rows[name] = {**row, **extra(row)}
            figures[name] = row["seconds"]
        except OutOfTime as e:
            rows[name] = {"cut": str(e)}
            break
        except Exception as e:  # noqa: BLE001 - a configuration that fails must not lose the others' figures
            rows[name] = {"failed": f"{type(e).__name__}: {e}"[:2000], "where": traceback.format_exc()[-2000:]}
            break
        finally:
            rows.update(memory(check))
            check.save()
            print(json.dumps({"config": key, name: rows.get(name)}), flush=True)


def memory(check: Check) -> dict:
    if check.device == "cuda":
        return {"peak_gpu_gib": round(torch.cuda.max_memory_allocated() / 2 ** 30, 2)}
    return {"peak_rss_gib": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2 ** 20, 2)}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--tiny", action="store_true", help="a tiny size (CDiT-Ti/2, an 8-channel SD-VAE): the CPU test")
    p.add_argument("--budget-s", type=float, default=420.0, help="stop starting steps after this (default 7 min)")
    p.add_argument("--out", default=os.path.join(os.environ.get("OUT", "."), "gpu_check.json"))
    args = p.parse_args(argv)
    from nwm.models.autoencoder import SDVAE
    from nwm.official import random_cdit, write_random_sd_vae
    device = "cuda" if torch.cuda.is_available() else "cpu"
    if device == "cpu":
        torch.set_num_threads(1)
    sizes = TINY if args.tiny else FULL
    check = Check(sizes, device, args.budget_s, Path(args.out))
    start = time.monotonic()
    with tempfile.TemporaryDirectory() as tmp:
        vae = SDVAE(write_random_sd_vae(Path(tmp) / "sd-vae-ft-ema", config=sizes.vae))
    cdit = random_cdit(sizes.model)
    check.result["build_s"] = round(time.monotonic() - start, 1)
    for mode, precision in CONFIGS:
        run_config(check, cdit, vae, f"{mode}-{precision}", mode == "graphs", precision)
    check.result["total_s"] = round(time.monotonic() - start, 1)
    check.save()
    print(f"wrote {check.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
