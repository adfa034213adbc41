"""The load test's CI variant: 20 concurrent clients mixing rollouts, rankings and ground-truth views for a
few seconds against a real ``nwm serve`` process on 127.0.0.1 with a small queue, so that it overloads.
The long variant (20 clients, 60 s) is ``bench/load_test.py`` -> bench/results/load.json."""
from __future__ import annotations

import importlib.util
import os
from pathlib import Path

import pytest

pytest.importorskip("viser")
pytest.importorskip("nwm.planning")

BENCH = Path(__file__).resolve().parents[1] / "bench" / "load_test.py"
DURATION = float(os.environ.get("NWM_LOAD_S", "8"))


def _bench():
    spec = importlib.util.spec_from_file_location("nwm_load_test", BENCH)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.slow
def test_twenty_clients_overload_a_small_queue_and_it_holds(tmp_path):
    bench = _bench()
    proc, base = bench.start_server(queue_size=4, data_dir=str(tmp_path))
    try:
        r = bench.run_load(base, clients=20, duration_s=DURATION, server_pid=proc.pid)
        alive = proc.poll() is None
    finally:
        proc.terminate()
        proc.wait(20)
    lat = r["latency_ms"]
    print(f"\nload ({r['clients']} clients, {r['elapsed_s']} s): {r['requests']} requests, {r['ok']} ok "
          f"({r['throughput_ok_per_s']}/s), p50 {lat['all']['p50']} ms, p99 {lat['all']['p99']} ms, "
          f"503 {r['rejected_503']}, queue max {r['queue_depth_max']}/{r['queue_capacity']}, rss {r['rss_mb']}, "
          f"statuses {r['status_counts']}")
    assert alive and r["server_ready_after"]
    assert r["n_problems"] == 0, r["problems"]
    assert r["other_5xx"] == 0 and r["rejected_without_retry_after"] == 0
    assert r["rejected_503"] > 0                       # it was overloaded, and said so
    assert r["queue_depth_max"] is not None and r["queue_depth_max"] <= r["queue_capacity"]
    for kind in ("rollout", "rank", "truth"):
        assert lat[kind]["n"] > 0, kind                # every kind got through
    rss = r["rss_mb"]
    assert rss["peak"] < 3000 and rss["peak"] - rss["before"] < 600, rss
