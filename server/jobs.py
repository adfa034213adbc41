"""The model worker: one thread owns the model; jobs queue (bounded), report progress, can be
cancelled, time out, and identical seeded requests reuse cached results.

    queue = JobQueue(capacity=8, timeout_s=300, torch_threads=1)
    queue.start(init=lambda: load_model())          # runs in the worker thread
    job = queue.submit("rollout", fn, cache_key=key, estimate_s=2.0)   # ExplorerError(503) when full
    job.wait(30); job.status, job.result

``fn(ctx)`` runs in the worker; it calls ``ctx.progress(done, total, **data)`` which raises
``JobCancelled`` / ``JobTimeout`` when the job was cancelled or ran past its deadline.
"""
from __future__ import annotations

import itertools
import logging
import secrets
import threading
import time
from collections import OrderedDict, deque
from dataclasses import dataclass, field
from typing import Any, Callable, Optional

from server.cache import BoundedCache
from server.errors import ExplorerError

log = logging.getLogger("nwm.server.jobs")

TERMINAL = ("done", "error", "cancelled", "timeout")


class JobCancelled(Exception):
    pass


class JobTimeout(Exception):
    pass




@dataclass
class Job:
    id: str
    kind: str
    fn: Callable[["JobContext"], Any]
    owner: Optional[str] = None
    cache_key: Optional[str] = None
    estimate_s: float = 1.0
    timeout_s: float = 300.0
    created: float = field(default_factory=time.time)
    started: Optional[float] = None
    finished: Optional[float] = None
    status: str = "queued"
    progress: float = 0.0
    message: str = ""
    result: Any = None
    error: Optional[str] = None
    error_status: int = 422
    cached: bool = False
    requesters: int = 1          # requests that share this job (identical seeded ones in flight)
    events: list = field(default_factory=list)
    on_done: list = field(default_factory=list)
    _cancel: threading.Event = field(default_factory=threading.Event)
    _done: threading.Event = field(default_factory=threading.Event)
    _seq: Any = field(default_factory=lambda: itertools.count())

    def emit(self, kind: str, /, **data) -> None:
        self.events.append({"seq": next(self._seq), "type": kind, "t": round(time.time(), 3), **data})

    def cancel(self) -> bool:
        if self.status in TERMINAL:
            return False
        self._cancel.set()
        return True

    @property
    def cancelled(self) -> bool:
        return self._cancel.is_set()

    def wait(self, timeout: float | None = None) -> bool:
        return self._done.wait(timeout)

    @property
    def done(self) -> bool:
        return self.status in TERMINAL

    def summary(self) -> dict:
        return {"id": self.id, "kind": self.kind, "status": self.status, "progress": round(self.progress, 4),
                "message": self.message, "error": self.error, "cached": self.cached, "created": self.created,
                "started": self.started, "finished": self.finished,
                "elapsed_s": None if self.started is None else round((self.finished or time.time()) - self.started, 4)}


class JobContext:
    def __init__(self, job: Job):
        self.job = job
        self.deadline = time.monotonic() + job.timeout_s

    def check(self) -> None:
        if self.job.cancelled:
            raise JobCancelled()
        if time.monotonic() > self.deadline:
            raise JobTimeout()

    def progress(self, done: float, total: float, message: str = "", **data) -> None:
        self.check()
        self.job.progress = float(done) / max(float(total), 1e-9)
        self.job.message = message
        self.job.emit("progress", done=done, total=total, progress=round(self.job.progress, 4), message=message, **data)


class JobQueue:
    def __init__(self, capacity: int = 8, timeout_s: float = 300.0, torch_threads: int = 1,
                 retry_after_s: int = 5, cache_size: int = 64, history: int = 512):
        self.capacity = capacity
        self.timeout_s = timeout_s
        self.torch_threads = torch_threads
        self.retry_after_s = retry_after_s
        self._pending: deque[Job] = deque()
        self._jobs: OrderedDict[str, Job] = OrderedDict()
        self._history = history
        self._cache: BoundedCache[str, Any] = BoundedCache(cache_size)
        self._inflight: dict[str, Job] = {}
        self._cv = threading.Condition()
        self._running: Optional[Job] = None
        self._thread: Optional[threading.Thread] = None
        self._stop = False
        self._rate: dict[str, float] = {}   # kind -> seconds per estimate unit (EMA), for ETAs
        self.ready = threading.Event()
        self.init_error: Optional[str] = None
        self.stats = {"submitted": 0, "done": 0, "error": 0, "cancelled": 0, "timeout": 0, "cache_hits": 0,
                      "rejected_full": 0}

    # ------------------------------------------------------------------ lifecycle
    def start(self, init: Callable[[], None] | None = None) -> None:
        def run():
            import torch
            torch.set_num_threads(self.torch_threads)
            try:
                if init is not None:
                    init()
            except Exception as e:  # noqa: BLE001 - reported through readiness
                log.exception("model worker failed to initialise")
                self.init_error = f"{type(e).__name__}: {e}"
            self.ready.set()
            self._loop()
        self._thread = threading.Thread(target=run, name="nwm-model-worker", daemon=True)
        self._thread.start()

    def stop(self, timeout: float = 10.0) -> None:
        with self._cv:
            self._stop = True
            for job in self._pending:
                job.cancel()
            if self._running is not None:
                self._running.cancel()
            self._cv.notify_all()
        if self._thread is not None:
            self._thread.join(timeout)

    @property
    def alive(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    # ------------------------------------------------------------------ submit / query
    def submit(self, kind: str, fn: Callable[[JobContext], Any], *, owner: str | None = None,
               cache_key: str | None = None, estimate_s: float = 1.0, timeout_s: float | None = None,
               on_done: Callable[[Job], None] | None = None) -> Job:
        with self._cv:
            self.stats["submitted"] += 1
            job = Job(id=secrets.token_hex(8), kind=kind, fn=fn, owner=owner, cache_key=cache_key,
                      estimate_s=float(estimate_s), timeout_s=float(timeout_s or self.timeout_s))
            if on_done is not None:
                job.on_done.append(on_done)
            cached = self._cache.get(cache_key) if cache_key is not None else None
            if cached is not None:
                self.stats["cache_hits"] += 1
                job.result, job.cached, job.status, job.progress = cached, True, "done", 1.0
                job.started = job.finished = time.time()
                job.emit("done", cached=True)
                self._remember(job)
                job._done.set()
                self._fire_done(job)
                return job
            if cache_key is not None and cache_key in self._inflight:
                shared = self._inflight[cache_key]   # identical request in flight: share it
                shared.requesters += 1
                if on_done is not None:
                    shared.on_done.append(on_done)
                return shared
            if len(self._pending) >= self.capacity:
                self.stats["rejected_full"] += 1
                raise ExplorerError(503, f"The model queue is full ({self.capacity} jobs waiting); try again in "
                                         f"{self.retry_after_s} s.")
            self._pending.append(job)
            if cache_key is not None:
                self._inflight[cache_key] = job
            self._remember(job)
            job.emit("queued", position=len(self._pending))
            self._cv.notify_all()
            return job

    def _remember(self, job: Job) -> None:
        self._jobs[job.id] = job
        while len(self._jobs) > self._history:
            old_id, old = next(iter(self._jobs.items()))
            if not old.done:
                break
            self._jobs.pop(old_id)

    def get(self, job_id: str) -> Optional[Job]:
        return self._jobs.get(job_id)

    def cancel(self, job_id: str) -> bool:
        with self._cv:
            job = self._jobs.get(job_id)
            if job is None or not job.cancel():
                return False
            if job in self._pending:          # never started: finish it now
                self._pending.remove(job)
                self._finish(job, "cancelled", error="cancelled before it started")
            return True

    def position(self, job: Job) -> int:
        """0: running (or done); n >= 1: n-th in line."""
        with self._cv:
            try:
                return list(self._pending).index(job) + 1
            except ValueError:
                return 0

    def eta_s(self, job: Job) -> float:
        with self._cv:
            ahead = list(self._pending)
            idx = ahead.index(job) if job in ahead else -1
            total = 0.0
            if self._running is not None and self._running is not job:
                r = self._running
                total += max(0.0, self._estimate(r) * (1 - r.progress))
            if idx >= 0:
                total += sum(self._estimate(j) for j in ahead[:idx])
                total += self._estimate(job)
            elif job is self._running:
                total += max(0.0, self._estimate(job) * (1 - job.progress))
            return round(total, 3)

    def _estimate(self, job: Job) -> float:
        return self.calibrated(job.kind, job.estimate_s)

    def calibrated(self, kind: str, estimate_s: float) -> float:
        """``estimate_s`` (the cost model's) scaled by how long this kind of job really took here so far."""
        return estimate_s * self._rate.get(kind, 1.0)

    def depth(self) -> int:
        with self._cv:
            return len(self._pending)

    # ------------------------------------------------------------------ worker
    def _loop(self) -> None:
        while True:
            with self._cv:
                while not self._pending and not self._stop:
                    self._cv.wait(0.5)
                if self._stop:
                    return
                job = self._pending.popleft()
                self._running = job
            self._run(job)
            with self._cv:
                self._running = None

    def _run(self, job: Job) -> None:
        import torch
        ctx = JobContext(job)
        job.started = time.time()
        job.status = "running"
        job.emit("started")
        try:
            ctx.check()
            # no_grad, not inference_mode: the compiled graphs were warmed up under no_grad, and a change
            # of grad mode would recompile them on the first request.
            with torch.no_grad():
                result = job.fn(ctx)
        except JobCancelled:
            self._finish(job, "cancelled", error="cancelled")
        except JobTimeout:
            self._finish(job, "timeout", error=f"the job ran past its {job.timeout_s:g} s limit", code=408)
        except ExplorerError as e:
            self._finish(job, "error", error=str(e), code=e.status)
        except BaseException as e:  # noqa: BLE001 - a failing job (even sys.exit) must leave the worker healthy
            error_id = "e-" + secrets.token_hex(6)
            log.exception("unexpected error %s in job %s (%s)", error_id, job.id, job.kind)
            self._finish(job, "error", code=500, error=f"the server failed ({type(e).__name__}: {e}); this is its "
                                                       f"bug, not the request's: report error id {error_id}")
        else:
            job.result = result
            elapsed = time.time() - job.started
            if job.estimate_s > 0:
                rate = elapsed / job.estimate_s
                old = self._rate.get(job.kind)
                self._rate[job.kind] = rate if old is None else 0.7 * old + 0.3 * rate
            if job.cache_key is not None:
                self._cache.put(job.cache_key, result)
            self._finish(job, "done")

    def _finish(self, job: Job, state: str, error: str | None = None, code: int = 422) -> None:
        with self._cv:
            if job.cache_key is not None and self._inflight.get(job.cache_key) is job:
                self._inflight.pop(job.cache_key)
        job.status, job.error, job.error_status = state, error, code
        job.finished = time.time()
        if state == "done":
            job.progress = 1.0
        self.stats[state] = self.stats.get(state, 0) + 1
        job.emit(state, error=error) if error else job.emit(state)
        log.info("job %s %s %s in %.3f s%s", job.id, job.kind, state,
                 (job.finished - job.started) if job.started else 0.0, f": {error}" if error else "")
        job._done.set()
        self._fire_done(job)

    @staticmethod
    def _fire_done(job: Job) -> None:
        for cb in job.on_done:
            try:
                cb(job)
            except Exception:  # noqa: BLE001
                log.exception("on_done callback of job %s failed", job.id)
