"""Renderer throughput: 64x64 frames per second at batch 16 on one thread, supersample 1 and 2.

Prints a table and writes bench/results/renderer.json. Run: .venv/bin/python bench/bench_renderer.py
"""
from __future__ import annotations

import os
import platform
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")   # one thread, before numpy loads its BLAS
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # run from a checkout

import numpy as np  # noqa: E402

from nwm.worlds import FAMILIES, make_map, render  # noqa: E402
from bench.costs import write_result  # noqa: E402

BATCH, SIZE, REPEATS, CALLS = 16, 64, 5, 10


def frames_per_second(world_map, poses, supersample: int) -> float:
    render(world_map, poses, SIZE, supersample=supersample)  # warm-up
    best = 0.0
    for _ in range(REPEATS):   # the best repeat: the machine is shared, slow repeats are other load
        start = time.perf_counter()
        for _ in range(CALLS):
            render(world_map, poses, SIZE, supersample=supersample)
        best = max(best, CALLS * len(poses) / (time.perf_counter() - start))
    return best


def main() -> dict:
    rng = np.random.default_rng(0)
    results = []
    for family in FAMILIES:
        world_map = make_map(family, 0)
        poses = world_map.sample_free_poses(BATCH, rng)
        for supersample in (1, 2):
            fps = frames_per_second(world_map, poses, supersample)
            results.append({"family": family, "segments": len(world_map.segments),
                            "cylinders": len(world_map.cylinders), "supersample": supersample,
                            "frames_per_s": round(fps, 1)})
            print(f"{family:6s} segments {len(world_map.segments):4d}  supersample {supersample}  "
                  f"{fps:8.0f} frames/s")
    report = {"image_size": SIZE, "batch": BATCH, "threads": 1, "repeats": REPEATS, "calls_per_repeat": CALLS,
              "statistic": "best repeat", "machine": platform.processor() or platform.machine(),
              "results": results}
    out = Path(__file__).resolve().parent / "results" / "renderer.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    write_result(out, report)
    print(f"wrote {out}")
    return report


if __name__ == "__main__":
    main()
