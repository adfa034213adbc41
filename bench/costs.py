"""What the benches share: the work a CDiT forward does (FLOPs), this CPU's measured peak, and timing.

The floor of a workload is its FLOPs divided by the peak GEMM throughput measured in the same run: no
implementation on this machine can beat it, so "measured / floor" says how much is left on the table.
"""
from __future__ import annotations

import statistics
import time
from pathlib import Path

import torch
from torch.utils.flop_counter import FlopCounterMode


def cdit_flops(cdit, batch: int = 1) -> float:
    """FLOPs of one denoiser forward at ``batch``: the counted matmuls and convolutions plus the attention
    products counted by hand (FlopCounterMode does not see CPU scaled_dot_product_attention)."""
    c, h = cdit.in_channels, cdit.input_size
    x = torch.zeros(batch, c, h, h)
    x_cond = torch.zeros(batch, cdit.context_size, c, h, h)
    t, y, rel_t = torch.zeros(batch, dtype=torch.long), torch.zeros(batch, 3), torch.zeros(batch)
    with torch.no_grad(), FlopCounterMode(display=False) as counter:
        cdit(x, t, y, x_cond, rel_t)
    tokens = (h // cdit.patch_size) ** 2
    context_tokens = cdit.context_size * tokens + 1  # + the learned bias_k / bias_v token
    d = cdit.hidden_size
    attention = 2 * 2 * tokens * (tokens + context_tokens) * d  # QK^T and AV, self + cross
    return float(counter.get_total_flops() + batch * len(cdit.blocks) * attention)


def drawn_path() -> torch.Tensor:
    """(1, 8, 3) metric per-step actions: 1 m straight on, then a 1.2 rad left curve (the benches' path)."""
    return torch.tensor([[[0.25, 0.0, 0.0]] * 4 + [[0.2, 0.0, 0.3]] * 4])


def context_of(wm, batch: int = 1) -> torch.Tensor:
    """A (batch, ctx, C, h, w) all-zero context of ``wm``'s latent shape: the work does not depend on it."""
    c, h = wm.cdit.in_channels, wm.cdit.input_size
    return torch.zeros(batch, wm.context_size, c, h, h)


def peak_gflops(dtype=torch.float32, size: int = 1024, repeats: int = 5) -> float:
    """Best-of-``repeats`` GEMM throughput (GFLOP/s) at the current thread count."""
    a, b = torch.randn(size, size, dtype=dtype), torch.randn(size, size, dtype=dtype)
    a @ b
    best = min(timed(lambda: a @ b) for _ in range(repeats))
    return 2 * size ** 3 / best / 1e9


def timed(fn) -> float:
    """Seconds one call of ``fn`` takes."""
    start = time.perf_counter()
    fn()
    return time.perf_counter() - start


def median_seconds(fn, repeats: int = 3, warmup: int = 1) -> float:
    for _ in range(warmup):
        fn()
    return statistics.median(timed(fn) for _ in range(repeats))


def _cpu_times() -> list[int] | None:
    try:
        return [int(v) for v in open("/proc/stat").readline().split()[1:]]
    except (OSError, ValueError):
        return None


class MachineLoad:
    """What else took this machine's CPU during a bench: the 1-minute load average at the start and the
    fraction of CPU time the hypervisor stole (/proc/stat), which slows every figure measured meanwhile.

        load = MachineLoad()   # starts counting
        ...
        out["machine_load"] = load.stop()
    """

    def __init__(self):
        import os
        self.loadavg_start, self._start = round(os.getloadavg()[0], 2), _cpu_times()

    def stop(self) -> dict:
        end, steal = _cpu_times(), None
        if self._start and end and len(end) > 7:
            delta = [b - a for a, b in zip(self._start, end)]
            steal = round(delta[7] / max(sum(delta), 1), 3)
        return {"loadavg_1min_at_start": self.loadavg_start, "cpu_steal_fraction": steal}


VALIDATION_WORLD = "data/embedded-val"   # `nwm world make --out data/embedded-val --split test --seed 7`
TRAINING_WORLD = "data/embedded"


def add_world_args(parser, root: Path) -> None:
    """--data (where the choice is scored: the validation world, never the test maps) and --train-data (whose
    training split gives the mean-frame baseline)."""
    parser.add_argument("--data", default=str(root / VALIDATION_WORLD),
                        help="the world the choice is scored on (default: the validation world, dataset seed 7)")
    parser.add_argument("--train-data", default=str(root / TRAINING_WORLD),
                        help="the world whose training split gives the mean frame")


def scored_split_and_mean_frame(data, train_data, image_size: int = 64):
    """(the held-out split of ``data``, the mean frame of ``train_data``'s training split)."""
    from nwm.data.source import DataSource
    from nwm.evaluate import mean_frame
    for folder in (data, train_data):
        if not (Path(folder) / "splits").is_dir():
            raise SystemExit(f"no dataset at {folder}: make it with `nwm world make` (see bench/costs.py)")
    opened = lambda folder, split: DataSource.from_options(folder).open_split(
        split, image_size=image_size, preload=True, progress=False)
    return opened(data, "test"), mean_frame(opened(train_data, "train"))


def write_result(path, result: dict) -> Path:
    """A bench's JSON result, its folder made if needed, with the CPU model and its precision flags
    (machines of one kind differ: bf16 is 2x faster than fp32 on one and 46x slower on another)."""
    import json
    from nwm.precision import machine_json
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"machine_info": machine_json(), **result}, indent=1))
    return path
