"""Precision by measurement: bf16 only where this machine runs it faster than fp32.

bf16 pays on CUDA and on CPUs with native bf16 units (AMX, AVX-512-BF16); elsewhere oneDNN emulates it,
and on an AMD EPYC without them a bf16 GEMM ran 46x slower than fp32 (torch 2.13, one thread). So no
choice here assumes: :func:`probe` times a GEMM and a 3x3 convolution in both precisions once per process,
and every "auto" (inference in :class:`nwm.world_model.WorldModel`, training's ``bf16: auto``) asks it.

    >>> probe("cpu").summary()
    'bf16 GEMM 0.02x, conv 0.03x the speed of fp32 on AMD EPYC (no avx512_bf16/amx_bf16): auto picks fp32'
"""
from __future__ import annotations

import functools
import os
import platform
import time
from dataclasses import dataclass
from pathlib import Path

import torch

# The CPU flags that decide how fast each precision runs (as /proc/cpuinfo spells them).
PRECISION_FLAGS = ("avx2", "fma", "avx512f", "avx512_bf16", "amx_bf16", "amx_tile", "avx512_fp16")
# bf16 at the op level must reach this fraction of fp32's speed before a model is even timed in it: a CPU
# that emulates bf16 (0.02-0.05x) is refused without spending seconds on model forwards.
GATE_SPEEDUP = 0.8
# A measured bf16 forward must be this much faster than fp32 to be chosen, so timing noise never picks the
# slower precision: at batch 1 bf16 gains little (0.9-1.1x here, bench/results/precision.json) and noise
# on a busy machine is about as large.
CHOOSE_SPEEDUP = 1.10


@dataclass(frozen=True)
class CpuInfo:
    model: str
    flags: tuple[str, ...]   # those of PRECISION_FLAGS this CPU reports
    capability: str          # the widest vector ISA torch dispatches to here
    onednn_max_isa: str | None = None  # ONEDNN_MAX_CPU_ISA, which can keep oneDNN off native bf16

    def as_json(self) -> dict:
        return {"model": self.model, "precision_flags": list(self.flags), "torch_capability": self.capability,
                "native_bf16": self.native_bf16, "onednn_max_cpu_isa": self.onednn_max_isa}

    @property
    def native_bf16(self) -> bool:
        return bool({"avx512_bf16", "amx_bf16"} & set(self.flags))

    def describe(self) -> str:
        flags = ", ".join(f for f in ("avx512_bf16", "amx_bf16") if f in self.flags) or "no avx512_bf16/amx_bf16"
        limit = f"; oneDNN limited to {self.onednn_max_isa}" if self.onednn_max_isa else ""
        return f"{self.model} ({flags}{limit})"


@functools.cache
def cpu_info() -> CpuInfo:
    """The CPU's model name and precision flags (Linux /proc/cpuinfo; elsewhere what platform knows)."""
    model, flags = platform.processor() or platform.machine(), set()
    cpuinfo = Path("/proc/cpuinfo")
    if cpuinfo.is_file():
        for line in cpuinfo.read_text().splitlines():
            key, _, value = line.partition(":")
            if key.strip() == "model name" and value.strip():
                model = value.strip()
            elif key.strip() == "flags":
                flags = set(value.split())
    capability = torch.backends.cpu.get_cpu_capability()
    return CpuInfo(model, tuple(f for f in PRECISION_FLAGS if f in flags), capability,
                   os.environ.get("ONEDNN_MAX_CPU_ISA"))


def machine_json() -> dict:
    """What every bench JSON records about the machine that produced it."""
    return {"cpu": cpu_info().as_json(), "torch": torch.__version__, "threads": torch.get_num_threads(),
            "machine": platform.machine()}


@dataclass(frozen=True)
class Bf16Probe:
    device: str
    gemm_speedup: float   # fp32 seconds / bf16 seconds (> 1: bf16 is faster)
    conv_speedup: float

    @property
    def worth_timing(self) -> bool:
        """bf16 is close enough to fp32 at the op level that a model may gain from it."""
        return min(self.gemm_speedup, self.conv_speedup) >= GATE_SPEEDUP

    @property
    def pays(self) -> bool:
        """bf16 is faster at the op level (what training's ``bf16: auto`` follows)."""
        return min(self.gemm_speedup, self.conv_speedup) >= CHOOSE_SPEEDUP

    def measured(self) -> str:
        """What was timed, and where."""
        where = torch.cuda.get_device_name(0) if self.device == "cuda" else cpu_info().describe()
        return f"bf16 GEMM {self.gemm_speedup:.2f}x, conv {self.conv_speedup:.2f}x the speed of fp32 on {where}"

    def summary(self) -> str:
        """The measurement and what inference's "auto" does with it."""
        verdict = ("auto picks bf16 where a model forward measures faster" if self.worth_timing
                   else "auto picks fp32")
        return f"{self.measured()}: {verdict}"

    def as_json(self) -> dict:
        return {"device": self.device, "gemm_speedup": round(self.gemm_speedup, 3),
                "conv_speedup": round(self.conv_speedup, 3), "training_bf16": self.pays, "summary": self.summary()}


def best_seconds(fn, repeats: int) -> float:
    """The fastest of ``repeats`` calls after one warm-up call (first calls pay for allocation and packing)."""
    fn()
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - start)
    return best


def speedup(fn, device: str = "cpu", repeats: int = 3) -> float:
    """fp32 seconds / bf16-autocast seconds of ``fn`` on ``device``, best of ``repeats`` (> 1: bf16 is faster)."""
    def run(bf16: bool):
        with torch.no_grad(), torch.autocast(device, dtype=torch.bfloat16, enabled=bf16):
            fn()
        if device == "cuda":
            torch.cuda.synchronize()
    return best_seconds(lambda: run(False), repeats) / best_seconds(lambda: run(True), repeats)


PROBE_REPEATS = 7  # best of 3 let a process's first conv timing swing from 1.6x to 0.8x; 7 holds within 0.1x


@functools.cache
def probe(device: str) -> Bf16Probe:
    """Time bf16 against fp32 once per process and device type ("cpu" or "cuda"; no default, so that every
    caller shares one cached measurement): a 256^3 GEMM (the denoiser's linear layers) and a 3x3 convolution
    (the autoencoder's), best of PROBE_REPEATS. Under a second on a CPU that emulates bf16."""
    if device == "cuda" and not torch.cuda.is_bf16_supported():
        return Bf16Probe("cuda", 0.0, 0.0)
    gen = torch.Generator().manual_seed(0)
    a, b = (torch.randn(256, 256, generator=gen).to(device) for _ in range(2))
    image = torch.randn(2, 32, 32, 32, generator=gen).to(device)
    weight = torch.randn(32, 32, 3, 3, generator=gen).to(device)
    return Bf16Probe(device, speedup(lambda: a @ b, device, PROBE_REPEATS),
                     speedup(lambda: torch.nn.functional.conv2d(image, weight, padding=1), device, PROBE_REPEATS))


def resolve_bf16(setting: bool | str, device: torch.device | str) -> tuple[bool, str]:
    """A training config's ``bf16`` (true | false | "auto") -> (use bf16 autocast, why)."""
    if setting is True or setting is False:
        return setting, f"bf16: {str(setting).lower()} in the config"
    if setting != "auto":
        raise ValueError(f"bf16 must be true, false or \"auto\", got {setting!r}")
    result = probe(torch.device(device).type)
    return result.pays, f"{result.measured()}: training uses {'bf16' if result.pays else 'fp32'}"


REMEMBERED_MAX = 16   # machines x models a choices file keeps (the newest)


def choices_key(model: str) -> str:
    """What a remembered "auto" choice holds for: this model on this CPU (its flags), torch and thread count."""
    import hashlib
    import json
    ident = {"model": model, "cpu": cpu_info().as_json(), "torch": torch.__version__,
             "threads": torch.get_num_threads()}
    return hashlib.sha256(json.dumps(ident, sort_keys=True).encode()).hexdigest()[:24]


def recall_choices(path, key: str) -> dict[int, bool]:
    """The bf16 choices per batch bucket remembered under ``key`` in the JSON file ``path`` ({} when none, or
    when the file is unreadable): "auto" decides batch 1 by a timing within noise of 1.0x on some CPUs, and a
    choice that flips between starts makes every start compile its graphs anew."""
    import json
    try:
        entry = json.loads(Path(path).read_text()).get(key) or {}
        return {int(b): bool(v) for b, v in (entry.get("bf16_by_batch_bucket") or {}).items()}
    except (OSError, ValueError, TypeError, AttributeError):
        return {}


def remember_choices(path, key: str, bf16_by_bucket: dict) -> None:
    """Keep ``bf16_by_bucket`` under ``key`` in ``path`` (best effort: a read-only folder only loses the memo)."""
    import json
    path = Path(path)
    try:
        data = json.loads(path.read_text()) if path.is_file() else {}
        data = data if isinstance(data, dict) else {}
    except (OSError, ValueError):
        data = {}
    data.pop(key, None)
    data[key] = {"bf16_by_batch_bucket": {str(b): bool(v) for b, v in sorted(bf16_by_bucket.items())},
                 "cpu": cpu_info().describe(), "torch": torch.__version__, "saved": round(time.time())}
    data = dict(list(data.items())[-REMEMBERED_MAX:])
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.name + ".tmp")
        tmp.write_text(json.dumps(data, indent=1))
        tmp.replace(path)
    except OSError:
        pass
