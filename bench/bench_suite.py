"""The performance suite: every workload a user feels, on the fast path, beside the official protocol and
the floor, for the shipped model on this CPU. One command, a printed table, JSON out.

    nice -n 19 python bench/bench_suite.py [--out bench/results/suite.json] [--skip-server] [--skip-train]

Fast path: the default sampler (nwm.diffusion.DEFAULT_SAMPLER_*, chosen by bench/bench_frontier.py),
latent feedback, one batch for every candidate and repeat, the compiled denoiser at precision "auto",
warmed up before timing; each workload's first call is reported apart (first_call_s) from the median of the
calls after it (fast_s). Official protocol: 250-step DDPM, decode -> re-encode after every frame, eager
fp32, same model, same batching. Its figures are measured in this run for one drive frame, and for the
longer workloads computed from unit costs measured in this run (ms per eager forward at that batch,
decode + encode at that batch) x the work they would do; the drive frame checks that estimate.
Floor: the denoiser FLOPs of the work / the peak GEMM rate measured in this run (bf16 peak where the
fast path runs bf16).
"""
from __future__ import annotations

import argparse
import json
import platform
import sys
from dataclasses import replace
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.costs import (MachineLoad, cdit_flops, context_of, drawn_path, median_seconds,  # noqa: E402
                         peak_gflops, timed, write_result)

OFFICIAL_STEPS = 250
HORIZON = 8


class UnitCosts:
    """Seconds per eager-fp32 denoiser forward and per decode+encode, by batch size, measured once each."""

    def __init__(self, eager):
        self.wm, self.forward, self.feedback = eager, {}, {}

    def forward_s(self, batch: int) -> float:
        if batch not in self.forward:
            from bench.bench_levers import forward_inputs
            inputs = forward_inputs(self.wm.cdit, batch)
            with torch.no_grad():
                self.forward[batch] = median_seconds(lambda: self.wm.cdit.forward_with_context(*inputs),
                                                     repeats=3 if batch < 64 else 1)
        return self.forward[batch]

    def feedback_s(self, batch: int) -> float:
        if batch not in self.feedback:
            z = torch.zeros(batch, self.wm.cdit.in_channels, self.wm.cdit.input_size, self.wm.cdit.input_size)
            self.feedback[batch] = median_seconds(lambda: self.wm.encode(self.wm.decode(z)), repeats=3)
        return self.feedback[batch]

    def official_s(self, batch: int, predictions: int, iterations: int = 1) -> float:
        per_prediction = OFFICIAL_STEPS * self.forward_s(batch) + self.feedback_s(batch)
        return iterations * predictions * per_prediction


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default=str(ROOT / "bench" / "results" / "suite.json"))
    p.add_argument("--skip-server", action="store_true", help="leave out the in-process server latencies")
    p.add_argument("--skip-train", action="store_true", help="leave out the training step cost")
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    from nwm.planning import CEMConfig, Energy, plan_cem, rank_policy_samples
    from nwm.planning.policy import load_policy
    from nwm.diffusion import DEFAULT_SAMPLER_KIND, DEFAULT_SAMPLER_STEPS
    from nwm.world_model import WorldModel

    load = MachineLoad()
    peak = {"fp32": peak_gflops(torch.float32), "bf16": peak_gflops(torch.bfloat16)}
    eager = WorldModel.from_shipped(device="cpu")
    fast = WorldModel.from_shipped(device="cpu", compile=True, precision="auto")
    kind, steps = DEFAULT_SAMPLER_KIND, DEFAULT_SAMPLER_STEPS
    sampler = fast.sampler(kind, steps)
    units = UnitCosts(eager)
    policy_source = load_policy(spacing=fast.spacing, horizon=HORIZON)
    goal = torch.zeros(1, 3, 64, 64)
    energy = Energy(fast, goal_image=goal[0], goal_latent=fast.encode(goal)[0])
    policy = policy_source(torch.zeros(1, 4, 3, 64, 64), goal)
    cem_official = CEMConfig()                               # N 120, top 5, 1 iteration, 3 repeats
    cem_single = CEMConfig(repeats=1)                        # 120 x 8, 1 iteration, one rollout each
    cem_skip = CEMConfig(time_skip=HORIZON)
    from server.schemas import PlanRequest
    d = PlanRequest(world={"family": "rooms", "seed": 0}, start={"x": 0, "y": 0, "yaw": 0},
                    goal={"x": 1, "y": 0, "yaw": 0})
    from server.planning_host import PLANNING_TIME_SKIP
    cem_default = CEMConfig(n_candidates=d.n, topk=d.topk, iterations=d.iterations, repeats=d.repeats,
                            parameterisation=d.parameterisation, first=d.first, time_skip=PLANNING_TIME_SKIP)
    cem_per_step = replace(cem_default, parameterisation="per_step")  # the default before: its cost beside
    path = drawn_path()
    drive = lambda: fast.decode(fast.predict(context_of(fast), path[:, 0], 1, sampler, seed=0))
    rank = lambda n, skip=1: lambda: rank_policy_samples(fast, context_of(fast)[0], policy, energy, n=n,
                                                         sampler=sampler, time_skip=skip)
    cem = lambda config: lambda: plan_cem(fast, context_of(fast)[0], energy, config, sampler=sampler, policy=policy)
    workloads = {  # name: (rows per batch, frames of motion, time skip, iterations, timed call)
        "live_drive_frame": (1, 1, 1, 1, drive),
        "rollout_8": (1, HORIZON, 1, 1, lambda: fast.rollout(context_of(fast), path, sampler, seed=0).frames(fast)),
        "rank_16": (16, HORIZON, 1, 1, rank(16)),
        "rank_32": (32, HORIZON, 1, 1, rank(32)),
        "cem_default": (cem_default.n_candidates * cem_default.repeats, HORIZON, PLANNING_TIME_SKIP,
                        cem_default.iterations, cem(cem_default)),
        "cem_default_per_step": (cem_default.n_candidates * cem_default.repeats, HORIZON, PLANNING_TIME_SKIP,
                                 cem_default.iterations, cem(cem_per_step)),
        "cem_official_120x8_r1": (120, HORIZON, 1, 1, cem(cem_single)),
        "cem_official_120x8_r3": (360, HORIZON, 1, 1, cem(cem_official)),
        # + time skip 8: the goal frame in one prediction (Eq. 2); the energy needs only the last frame
        "rank_32_skip8": (32, HORIZON, HORIZON, 1, rank(32, HORIZON)),
        "cem_official_120x8_r3_skip8": (360, HORIZON, HORIZON, 1, cem(cem_skip)),
    }
    warm = fast.warm_up(sorted({rows for rows, *_ in workloads.values()}), sampler)
    print(f"warm-up (compile) seconds per batch size: {warm}", flush=True)
    rows = {}
    for name, (batch, frames, skip, iterations, call) in workloads.items():
        first = timed(call)  # what a first request pays for anything the warm-up did not cover
        seconds = median_seconds(call, repeats=5 if batch == 1 else 1, warmup=0)
        predictions = frames // skip
        flops = predictions * iterations * steps * cdit_flops(fast.cdit, batch)
        floor = flops / (peak["bf16" if fast.uses_bf16(batch) else "fp32"] * 1e9)
        official = units.official_s(batch, frames, iterations)  # one prediction per frame, 250 steps each
        rows[name] = {"batch": batch, "frames": frames, "time_skip": skip, "predictions": predictions,
                      "iterations": iterations, "fast_s": round(seconds, 3), "first_call_s": round(first, 3),
                      "official_protocol_s": round(official, 2),
                      "speedup_vs_official": round(official / seconds, 1), "floor_s": round(floor, 4),
                      "fast_over_floor": round(seconds / floor, 1)}
        print(name, rows[name], flush=True)
    rows["live_drive_frame"]["frames_per_second"] = round(1 / rows["live_drive_frame"]["fast_s"], 2)
    rows["cem_default"]["over_per_step"] = round(rows["cem_default"]["fast_s"] / rows["cem_default_per_step"]["fast_s"], 3)
    sampling_cost = {}  # ms per imagined frame (denoise + decode) at the default sampler, eager and fast
    for label, wm in (("eager_fp32", eager), ("fast_path", fast)):
        for batch in (1, 16):
            deltas = path[:, 0].expand(batch, 3)
            frame = lambda: wm.decode(wm.predict(context_of(wm, batch), deltas, 1, wm.sampler(kind, steps), seed=0))
            sampling_cost[f"{label}_batch{batch}_ms_per_frame"] = round(
                median_seconds(frame, repeats=3) * 1000 / batch, 2)
    print("sampling cost:", sampling_cost, flush=True)
    from bench.bench_levers import forward_inputs
    inputs, threads = forward_inputs(eager.cdit, 1), {}
    for n_threads in (1, 2):  # why the worker pins one thread: two collapse when anything else runs
        torch.set_num_threads(n_threads)
        with torch.no_grad():
            threads[f"{n_threads}_ms_per_forward_batch1"] = round(
                median_seconds(lambda: eager.cdit.forward_with_context(*inputs), repeats=10) * 1000, 2)
    torch.set_num_threads(1)
    print("threads:", threads, flush=True)
    official_frame = timed(lambda: eager.decode(eager.predict(context_of(eager), path[:, 0], 1,
                                                              eager.sampler("ddpm", OFFICIAL_STEPS, timestep_spacing="leading"),
                                                              seed=0)))
    drive = rows["live_drive_frame"]  # one frame: measured outright, so its ratio is against the measurement
    drive["official_protocol_measured_s"] = round(official_frame, 2)
    drive["speedup_vs_official"] = round(official_frame / drive["fast_s"], 1)
    drive["speedup_vs_official_basis"] = "official_protocol_measured_s"
    out = {"model": fast.name, "threads": 1, "torch": torch.__version__, "machine": platform.machine(),
           "fast_path": {"sampler": kind, "steps": steps, "timestep_spacing": sampler.timestep_spacing,
                         "feedback": "latent", "compile": True,
                         "precision": "auto", "warm_up_s": warm},
           "official_protocol": {"sampler": "ddpm", "steps": OFFICIAL_STEPS, "timestep_spacing": "leading",
                                 "feedback": "decode", "compile": False,
                                 "precision": "fp32"},
           "policy": policy_source.name, "peak_gemm_gflops": {k: round(v, 1) for k, v in peak.items()},
           "unit_costs_eager_fp32": {"forward_s": {str(b): round(v, 4) for b, v in units.forward.items()},
                                     "decode_encode_s": {str(b): round(v, 4) for b, v in units.feedback.items()}},
           "workloads": rows, "sampling_cost": sampling_cost, "threads_eager_fp32": threads,
           "targets": {"live_drive_fps": ">= 10", "rank_32_s": "<= 10", "cem_official_120x8_s": "<= 60",
                       "speedup_vs_official": ">= 20"}}
    if not args.skip_server:
        from bench import bench_explorer
        server_out = Path(args.out).with_name("explorer.json")
        bench_explorer.main(["--compile", "--out", str(server_out)])
        out["server"] = json.loads(server_out.read_text())
    if not args.skip_train:
        from bench import bench_train
        train_out = Path(args.out).with_name("train_step.json")
        bench_train.main(["--out", str(train_out)])
        out["train_step"] = json.loads(train_out.read_text())
    out["machine_load"] = load.stop()
    write_result(args.out, out)
    print(f"\n{'workload':<24}{'fast s':>10}{'official s':>13}{'x faster':>10}{'floor s':>10}")
    for name, r in rows.items():
        print(f"{name:<24}{r['fast_s']:>10.3f}{r['official_protocol_s']:>13.1f}{r['speedup_vs_official']:>10.1f}"
              f"{r['floor_s']:>10.4f}")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
