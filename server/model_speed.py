"""The hosted model's speed: its levers (precision, compilation), the warm-up before the server says ready, and
the compiled graphs built after it, in the background.

A first start of `make serve` must be usable in seconds, and building a graph costs 10-45 s on a 2-core CPU
(docs/performance.md, Compilation and bf16). So the server is ready after one eager prediction; with compile on,
every graph the settings list (``compile_batches``: the denoiser's and the decoder's at each size) is then built
in a low-priority thread of its own while the worker serves, each size running eager until its graph is built."""
from __future__ import annotations

import atexit
import logging
import os
import threading
import time
from typing import Callable, Optional

import torch

from nwm.world_model import GRAPH_PARTS
from server.model_host import WarmUpProgress

PRECISION_CHOICES = "precision_choices.json"   # in the data dir: "auto"'s choices, reused by later starts

log = logging.getLogger("nwm.server.speed")
_BUILDING = threading.Lock()   # one background build at a time (a switched-to model's waits for the last one's)
# A kernel of no use but its build: the first C++ build of a process makes the precompiled header every inductor
# kernel of this process is built with (the same flags, so the same header).
_PREWARM_KERNEL = ('#include <torch/csrc/inductor/cpp_prefix.h>\n'
                   'extern "C" void kernel(float* out_ptr0) { out_ptr0[0] = 0.0f; }\n')
_compiler_prepared = False
_exit_hook = False

Task = tuple[tuple[str, ...], int]   # (the parts, the batch size) of one background build


def _exit_now_if_building() -> None:
    """At exit (atexit), while a background build is inside a compile: end the process now. A compile cannot
    be interrupted, and finalising the interpreter under it aborts ("terminate called without an active
    exception"); its graph is of no use to a process that ends, and the compile cache keeps only finished
    builds."""
    if _BUILDING.locked():
        logging.shutdown()
        os._exit(0)


def prepare_cpu_compiler() -> None:
    """Take two costs of a first compile on CPU off its path: inductor's dry builds of a test program per vector
    ISA the CPU reports (2-4 s each, one after another: ``cpp.vec_isa_ok`` trusts the CPU's flags instead; the
    narrower checks of bf16, VNNI and AMX still build; TORCHINDUCTOR_VEC_ISA_OK set keeps its say), and the build
    of the precompiled header every kernel includes (~5 s), which a thread of its own makes while the first
    graph is traced. Both are cached on disk, so a second start pays neither."""
    global _compiler_prepared
    if _compiler_prepared:
        return
    _compiler_prepared = True

    def trust_vec_isa():   # inductor's config is thread-local: set in each thread that may pick the ISA first
        import torch._inductor.config as inductor_config
        if inductor_config.cpp.vec_isa_ok is None and os.environ.get("TORCHINDUCTOR_VEC_ISA_OK") is None:
            inductor_config.cpp.vec_isa_ok = True

    def prewarm():
        try:
            trust_vec_isa()
            from torch._inductor.codecache import CppPythonBindingsCodeCache
            CppPythonBindingsCodeCache.load_pybinding(["float*"], _PREWARM_KERNEL)
        except Exception:  # noqa: BLE001 - only a head start: the graph's own build makes it otherwise
            log.debug("prewarming the C++ compiler failed", exc_info=True)
    try:
        trust_vec_isa()
    except Exception:  # noqa: BLE001 - an inductor without the knob compiles as it always did
        log.debug("inductor vec_isa_ok not set", exc_info=True)
        return
    threading.Thread(target=prewarm, name="nwm-compiler-prewarm", daemon=True).start()


class ModelSpeed:
    """The settings' speed levers applied to a model, its warm-up before ready (``progress``, read by readiness)
    and the graphs built after ready (``background``: the thread building them; the card's ``speed`` says which
    sizes have a graph, which are pending and which is building)."""

    def __init__(self, settings, progress: WarmUpProgress):
        self.settings, self.progress = settings, progress
        self.background: Optional[threading.Thread] = None

    # ------------------------------------------------------------------ levers
    def apply(self, wm) -> None:
        """The settings' precision and compilation on ``wm`` (a no-op when it has them: a kept model keeps its
        compiled graphs). With compile on, "auto" takes the precision choices of this model's last start on this
        machine (a choice timed anew can flip at batch 1, where bf16 gains ~1.0x eager, and a flipped choice
        builds every graph anew)."""
        s = self.settings
        if (wm.precision, wm.compiled) != (s.precision, s.compile):
            wm.set_speed(precision=s.precision, compile=s.compile, bf16_by_bucket=self._recalled(wm))

    def _choices_file(self):
        return self.settings.data_path / PRECISION_CHOICES

    def _recalled(self, wm) -> dict | None:
        from nwm import precision
        if not (self.settings.compile and self.settings.precision == "auto"):
            return None
        return precision.recall_choices(self._choices_file(), precision.choices_key(wm.name))

    def _remember(self, wm) -> None:
        from nwm import precision
        if not (self.settings.compile and wm.precision == "auto"):
            return
        chosen = {int(b): v for b, v in wm.precision_choices()["bf16_by_batch_bucket"].items()}
        if chosen:
            precision.remember_choices(self._choices_file(), precision.choices_key(wm.name), chosen)

    # ------------------------------------------------------------------ before ready
    def warm_up(self, wm, card: dict) -> None:
        """The levers, then one eager prediction at batch 1 in the worker (weight packing and allocation happen
        here, before ready; no graph is built: with compile on, :meth:`build_rest` builds them after)."""
        self.apply(wm)
        self.progress.start((1,))
        seconds = wm.warm_up((1,), on_batch=self.progress.finished, only=True, parts=())
        self._remember(wm)
        card["speed"] = self.record(wm, seconds, self.tasks(wm))

    def tasks(self, wm) -> list[Task]:
        """The graphs left to build: both parts' at every warm-up size, in the settings' order (batch 1 first by
        default: the drive and rollouts), those ``wm`` has none of yet; none for an eager model."""
        graphs = wm.graph_batches()
        if not graphs:
            return []
        tasks = []
        for n in dict.fromkeys(int(n) for n in self.settings.compile_batches):
            parts = tuple(p for p in GRAPH_PARTS if n not in graphs[p])
            if parts:
                tasks.append((parts, n))
        return tasks

    def record(self, wm, warm_up_s: dict, pending=(), built: dict | None = None, building: bool = False,
               error: str | None = None) -> dict:
        """The card's ``speed``: the levers, the warm-up's seconds before ready (``warm_up_s``), which batch sizes
        each part has a graph for now (``graphs``; any other size runs eager), those still to build, in order
        (``pending``; ``building``: the first of them is being built now) and the seconds of those built
        (``background_s``)."""
        pending = [{"parts": list(parts), "batch": n} for parts, n in pending]
        return {"precision": self.settings.precision, "compile": wm.compiled, "warm_up_s": dict(warm_up_s),
                "graphs": wm.graph_batches(), "pending": pending,
                "building": pending[0] if building and pending else None,
                "background_s": dict(built or {}), **({"compile_error": error} if error else {})}

    # ------------------------------------------------------------------ after ready
    def build_rest(self, wm, card: dict, hosted: Callable[[], object], built_batch: Callable[[int], None]) -> None:
        """Build :meth:`tasks` in a thread of its own, after ready, while the worker serves: each size runs eager
        until its graph is built (no request waits for a compile). The thread runs at a lower priority and
        compiles on one core, so that a drive beside it keeps its pace (beside a compile at full speed an eager
        step took 2-5x as long on a 2-core CPU; at this priority 1.0-1.7x). It stops when ``hosted()`` is no
        longer ``wm`` (a switch); ``built_batch(n)`` is told as each size's graphs are built. A build that fails
        leaves its size and the rest eager, and says so on the card."""
        tasks = self.tasks(wm)
        if not tasks:
            return
        if wm.device.type == "cpu":
            prepare_cpu_compiler()
        import torch._dynamo
        # torch's settings are the worker thread's own (inductor's and dynamo's configs are thread-local)
        threads, recompile_limit = torch.get_num_threads(), torch._dynamo.config.recompile_limit
        warm_up_s = dict(card["speed"]["warm_up_s"])

        def run():
            torch.set_num_threads(threads)   # inductor builds each kernel for the calling thread's thread count
            torch._dynamo.config.recompile_limit = recompile_limit
            try:
                os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), 10)   # this thread (Linux)
            except (AttributeError, OSError):
                pass
            import torch._inductor.config as inductor_config
            built: dict[str, float] = {}
            with _BUILDING:
                for i, (parts, n) in enumerate(tasks):
                    if hosted() is not wm:   # switched away: the rest waits until it is hosted again
                        card["speed"] = self.record(wm, warm_up_s, tasks[i:], built)
                        return
                    card["speed"] = self.record(wm, warm_up_s, tasks[i:], built, building=True)
                    t0 = time.perf_counter()
                    try:
                        with inductor_config.patch(compile_threads=1):
                            wm.warm_up((n,), only=True, parts=parts)
                    except Exception as e:  # noqa: BLE001 - the sizes left simply stay eager
                        log.exception("building the %s graph at batch %d failed; it stays eager", parts, n)
                        card["speed"] = self.record(wm, warm_up_s, (), built,
                                                    error=f"{type(e).__name__}: {str(e)[:300]}")
                        return
                    key = f"{'+'.join(parts)}@{n}"
                    built[key] = round(time.perf_counter() - t0, 3)
                    log.info("built the %s graph at batch %d after ready, in %.1f s", " and ".join(parts), n,
                             built[key])
                    card["speed"] = self.record(wm, warm_up_s, tasks[i + 1:], built)
                    built_batch(n)
                self._remember(wm)

        global _exit_hook
        if not _exit_hook:
            _exit_hook = True
            atexit.register(_exit_now_if_building)
        self.background = threading.Thread(target=run, name="nwm-warm-up-rest", daemon=True)
        self.background.start()
