"""A bounded load test of the explorer: N concurrent clients mixing rollouts, policy rankings and
ground-truth views for a fixed time against a real ``nwm serve`` on 127.0.0.1 (its own process), while a
monitor samples the queue depth and the server's resident memory.

    nice -n 19 .venv/bin/python bench/load_test.py                    # 20 clients, 60 s -> bench/results/load.json
    nice -n 19 .venv/bin/python bench/load_test.py --clients 20 --duration 8 --queue-size 4 --out -

What it checks and reports: every answer is 200, 202 (a wait that ran out), or 503 with Retry-After (queue
full); no other 4xx/5xx; the queue never holds more than its capacity; the server's RSS; latency p50/p99
per kind and overall (successful requests, request -> full answer); throughput (successes per second).
Traffic goes to loopback only, and stops at the deadline. The model is the untrained tiny one unless
``--shipped NAME`` is given (2 DDIM steps either way).
"""
from __future__ import annotations

import argparse
import json
import os
import random
import re
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import httpx

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))  # run from a checkout

from bench.costs import write_result  # noqa: E402
KINDS = ("rollout", "rank", "truth")


def _rss_mb(pid: int) -> float | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    except OSError:
        return None
    return None


def _pct(values, q):
    if not values:
        return None
    v = sorted(values)
    return round(v[min(len(v) - 1, max(0, int(round(q / 100 * (len(v) - 1)))))] * 1000, 1)


def start_server(queue_size: int, data_dir: str, shipped: str | None = None, retry_after: int = 1):
    """``nwm serve`` in its own process on 127.0.0.1 (port chosen by the OS); returns (process, base URL)."""
    cfg = Path(data_dir) / "load.yaml"
    cfg.write_text(f"host: 127.0.0.1\nport: 0\nqueue_size: {queue_size}\nretry_after_s: {retry_after}\n"
                   f"default_sampler_steps: 2\nviser: false\ndata_dir: {data_dir}\ntorch_threads: 1\n"
                   + (f"shipped: {shipped}\n" if shipped else "untrained: true\n"))
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "PYTHONPATH": str(REPO)}
    proc = subprocess.Popen([sys.executable, "-m", "nwm.cli", "serve", "--config", str(cfg)], cwd=REPO, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    line = ""
    end = time.time() + 120
    while time.time() < end:
        line = proc.stdout.readline()
        m = re.search(r"http://127\.0\.0\.1:(\d+)/", line or "")
        if m:
            base = f"http://127.0.0.1:{m.group(1)}"
            break
        if not line and proc.poll() is not None:
            raise RuntimeError(f"the server did not start (exit {proc.returncode})")
    else:
        proc.kill()
        raise RuntimeError("the server printed no URL in time")
    threading.Thread(target=lambda: [None for _ in proc.stdout], daemon=True).start()   # drain its output
    with httpx.Client(base_url=base, timeout=5) as c:
        while time.time() < end:
            try:
                if c.get("/api/ready").status_code == 200:
                    return proc, base
            except httpx.HTTPError:
                pass
            time.sleep(0.1)
    proc.kill()
    raise RuntimeError("the server did not become ready in time")


def run_load(base: str, clients: int = 20, duration_s: float = 60.0, server_pid: int | None = None,
             mix=(0.4, 0.2, 0.4), seed: int = 0) -> dict:
    """Drive the server at ``base`` with ``clients`` threads for ``duration_s``; returns the figures."""
    with httpx.Client(base_url=base, timeout=10) as c:
        start = c.get("/api/worlds/rooms/3/start").json()
        capacity = c.get("/api/jobs").json()["capacity"]
    goal = {"x": start["x"] + 1.0, "y": start["y"], "yaw": start["yaw"]}
    lock = threading.Lock()
    lat = {k: [] for k in KINDS}
    counts = {k: {} for k in KINDS}
    problems: list[str] = []
    retry_after_missing = [0]
    t_begin = time.monotonic()
    deadline = t_begin + duration_s

    def request(c, kind, rng):
        if kind == "rollout":
            body = {"world": {"family": "rooms", "seed": 3}, "start": start,
                    "actions": [[0.25, 0.0, rng.uniform(-0.2, 0.2)] for _ in range(3)],
                    "settings": {"sampler": "ddim", "steps": 2, "seed": rng.randrange(1000)},
                    "wait": True, "wait_s": 30}
            return c.post("/api/rollouts", json=body)
        if kind == "rank":
            body = {"world": {"family": "rooms", "seed": 3}, "start": start, "goal": goal, "n": 4, "horizon": 3,
                    "settings": {"sampler": "ddim", "steps": 2, "seed": rng.randrange(1000)}, "wait": True,
                    "wait_s": 30}
            return c.post("/api/planning/rank", json=body)
        poses = [[start["x"] + rng.uniform(-0.5, 0.5), start["y"] + rng.uniform(-0.5, 0.5), rng.uniform(-3, 3)]
                 for _ in range(4)]
        return c.post("/api/worlds/truth", json={"world": {"family": "rooms", "seed": 3}, "poses": poses, "size": 64})

    def client(i):
        rng = random.Random(seed * 1000 + i)
        with httpx.Client(base_url=base, timeout=60) as c:
            while time.monotonic() < deadline:
                kind = rng.choices(KINDS, weights=mix)[0]
                t0 = time.monotonic()
                try:
                    r = request(c, kind, rng)
                    code = r.status_code
                except httpx.HTTPError as e:
                    code = type(e).__name__
                dt = time.monotonic() - t0
                with lock:
                    counts[kind][code] = counts[kind].get(code, 0) + 1
                    if code == 200:
                        lat[kind].append(dt)
                    elif code == 503:
                        if "retry-after" not in r.headers:
                            retry_after_missing[0] += 1
                    elif code != 202:
                        problems.append(f"{kind}: {code} {getattr(locals().get('r'), 'text', '')[:200]}")
                if code == 503:       # back off as told (capped so the load stays on), with jitter
                    time.sleep(min(float(r.headers.get("retry-after", 1)), 0.5) * rng.uniform(0.5, 1.0))

    depths, rss = [], []

    def monitor():
        with httpx.Client(base_url=base, timeout=5) as c:
            while time.monotonic() < deadline:
                try:
                    depths.append(c.get("/api/jobs").json()["depth"])
                except (httpx.HTTPError, ValueError, KeyError):
                    pass
                if server_pid:
                    m = _rss_mb(server_pid)
                    if m is not None:
                        rss.append(round(m, 1))
                time.sleep(0.25)

    rss_before = _rss_mb(server_pid) if server_pid else None
    threads = [threading.Thread(target=client, args=(i,), daemon=True) for i in range(clients)]
    mon = threading.Thread(target=monitor, daemon=True)
    mon.start()
    for t in threads:
        t.start()
    for t in threads:
        t.join(duration_s + 90)
    mon.join(10)
    elapsed = time.monotonic() - t_begin
    with httpx.Client(base_url=base, timeout=10) as c:
        ready = c.get("/api/ready")
        stats = ready.json().get("stats", {})
    all_lat = [v for k in KINDS for v in lat[k]]
    ok = len(all_lat)
    five_xx = sum(n for k in KINDS for code, n in counts[k].items() if isinstance(code, int) and code >= 500
                  and code != 503)
    return {
        "clients": clients, "duration_s": duration_s, "elapsed_s": round(elapsed, 2), "queue_capacity": capacity,
        "mix": dict(zip(KINDS, mix)),
        "requests": sum(n for k in KINDS for n in counts[k].values()),
        "ok": ok, "throughput_ok_per_s": round(ok / elapsed, 2),
        "latency_ms": {"all": {"p50": _pct(all_lat, 50), "p99": _pct(all_lat, 99), "n": ok},
                       **{k: {"p50": _pct(lat[k], 50), "p99": _pct(lat[k], 99), "n": len(lat[k]),
                              "per_s": round(len(lat[k]) / elapsed, 2)} for k in KINDS}},
        "status_counts": {k: {str(code): n for code, n in sorted(counts[k].items(), key=lambda x: str(x[0]))}
                          for k in KINDS},
        "rejected_503": sum(counts[k].get(503, 0) for k in KINDS), "rejected_without_retry_after": retry_after_missing[0],
        "other_5xx": five_xx, "problems": problems[:20], "n_problems": len(problems),
        "queue_depth_max": max(depths) if depths else None, "queue_depth_samples": len(depths),
        "rss_mb": {"before": rss_before and round(rss_before, 1), "peak": max(rss) if rss else None,
                   "end": rss[-1] if rss else None,
                   "first_half_peak": max(rss[: len(rss) // 2]) if len(rss) > 1 else None,
                   "second_half_peak": max(rss[len(rss) // 2:]) if len(rss) > 1 else None},
        "server_ready_after": ready.status_code == 200, "server_stats": stats,
    }


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--clients", type=int, default=20)
    p.add_argument("--duration", type=float, default=60.0)
    p.add_argument("--queue-size", type=int, default=8)
    p.add_argument("--shipped", default=None, help="a shipped model name (default: the untrained tiny model)")
    p.add_argument("--out", default=str(REPO / "bench" / "results" / "load.json"), help="JSON out ('-': stdout)")
    p.add_argument("--note", default="", help="what else ran on the machine (recorded in the JSON)")
    args = p.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="nwm-load-") as data_dir:
        proc, base = start_server(args.queue_size, data_dir, args.shipped)
        try:
            result = run_load(base, args.clients, args.duration, server_pid=proc.pid)
            result["server_alive_after"] = proc.poll() is None
        finally:
            proc.terminate()
            try:
                proc.wait(20)
            except subprocess.TimeoutExpired:
                proc.kill()
    result["model"] = args.shipped or "untrained-tiny"
    result["machine"] = {"cpus": os.cpu_count(), "note": args.note}
    if args.out != "-":
        write_result(args.out, result)
    print(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
