"""The explorer's server as the browser bench runs it, and the CPU a process tree takes (``bench_browser``).

``Server`` is ``nwm serve`` in a subprocess on a free loopback port: cold start -> ``/api/ready``, the API, the
job times the server saw; ``descendants`` / ``cpu_ticks`` / ``chromium_pids`` read /proc for the cores a tree uses.
"""
from __future__ import annotations

import json
import os
import re
import subprocess
import threading
import time
import urllib.error
import urllib.request
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MODEL = "embedded-ti"


class StepTimeout(RuntimeError):
    """A step of the bench that did not finish in its time: says which."""


def wait_until(pred, timeout: float, step: str, every: float = 0.1):
    end = time.time() + timeout
    while time.time() < end:
        value = pred()
        if value:
            return value
        time.sleep(every)
    raise StepTimeout(f"step '{step}' timed out after {timeout:.0f} s")


class Server:
    """``nwm serve`` in a subprocess on a free loopback port (its own process group, ended by its pid)."""

    def __init__(self, data_dir: str, compile_model: bool, kernel_cache: str | None = None):
        """``kernel_cache``: the compiler's cache directory (an empty one: a first start on a machine)."""
        self.t0 = time.time()
        self.cmd = [str(ROOT / ".venv" / "bin" / "nwm"), "serve", *(["--compile"] if compile_model else []),
                    "--shipped", MODEL, "--host", "127.0.0.1", "--port", "0", "--data-dir", data_dir]
        env = {**os.environ, **({"TORCHINDUCTOR_CACHE_DIR": kernel_cache} if kernel_cache else {})}
        self.proc = subprocess.Popen(self.cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                     start_new_session=True, env=env)
        self.lines: list[str] = []
        self.url, self.last_ready = None, None
        threading.Thread(target=self._read, daemon=True).start()

    def wait_ready(self, timeout: float):
        """Cold start: the process prints its URL, then /api/ready answers 200 (the model is warmed up)."""
        self.url = wait_until(lambda: self._url_or_exit(), 120, "server prints its URL")
        self.url_s = round(time.time() - self.t0, 2)
        self.ready = wait_until(self._ready, timeout, "server ready (/api/ready)", every=0.5)
        self.ready_s = round(time.time() - self.t0, 2)

    def wait_compiled(self, timeout: float):
        """After ready, with --compile: the graphs the server builds in the background are built (/api/ready's
        speeding_up is 0), so that the timed steps run what a user gets after the first minute or two."""
        wait_until(lambda: (self._ready() or {}).get("speeding_up") == 0, timeout, "graphs built after ready",
                   every=1.0)
        self.compiled_s = round(time.time() - self.t0, 2)

    def _read(self):
        for line in self.proc.stdout:
            self.lines.append(line.rstrip())

    def _alive(self):
        if self.proc.poll() is not None:
            raise RuntimeError(f"nwm serve exited ({self.proc.returncode}): " + "\n".join(self.lines[-20:]))

    def _url_or_exit(self):
        self._alive()
        m = next((re.search(r"(http://127\.0\.0\.1:\d+)/", l) for l in self.lines if "http://" in l), None)
        return m.group(1) if m else None

    def _ready(self):
        self._alive()
        try:
            with urllib.request.urlopen(self.url + "/api/ready", timeout=5) as r:
                return json.loads(r.read())
        except urllib.error.HTTPError as e:   # 503 while warming up; its body says how far
            self.last_ready = json.loads(e.read() or b"null")
            if self.last_ready and self.last_ready.get("error"):
                raise RuntimeError(f"the server's model worker failed: {self.last_ready['error']}") from None
        except (urllib.error.URLError, OSError):
            pass
        return None

    def api(self, method: str, path: str, body=None, timeout: float = 30):
        data = None if body is None else json.dumps(body).encode()
        req = urllib.request.Request(self.url + path, data=data, method=method,
                                     headers={"content-type": "application/json"} if data else {})
        with urllib.request.urlopen(req, timeout=timeout) as r:
            return json.loads(r.read())

    def job_times(self, job_id) -> dict:
        """The job's queue wait and run time as the server saw them."""
        j = self.api("GET", f"/api/jobs/{job_id}") if job_id else {}
        if j.get("started") is None or j.get("finished") is None:
            return {"status": j.get("status")}
        return {"status": j["status"], "queue_wait_s": round(j["started"] - j["created"], 3),
                "run_s": round(j["finished"] - j["started"], 3)}

    def stop(self):
        self.proc.terminate()
        try:
            self.proc.wait(20)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(10)


def _stat(pid) -> list[str]:
    """/proc/<pid>/stat after the command name: [state, ppid, ...]; [] once the process is gone."""
    try:
        return open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()
    except (OSError, IndexError):
        return []


def descendants(pid: int) -> list[int]:
    kids: dict[int, list[int]] = {}
    for d in filter(str.isdigit, os.listdir("/proc")):
        if fields := _stat(d):
            kids.setdefault(int(fields[1]), []).append(int(d))
    out, todo = [], [pid]
    while todo:
        out.append(todo.pop())
        todo += kids.get(out[-1], [])
    return out


def cpu_ticks(pids) -> int:
    return sum(int(f[11]) + int(f[12]) for f in map(_stat, pids) if f)  # utime + stime


def chromium_pids() -> list[int]:
    def comm(p):
        try:
            return open(f"/proc/{p}/comm").read()
        except OSError:
            return ""
    return [p for p in descendants(os.getpid()) if comm(p).startswith("chrom")]
