"""Fuzzing the explorer's HTTP API with schemathesis, generated from the app's own OpenAPI schema
(positive and negative cases for every operation), bounded in count and time: zero 5xx, zero errors
that only the catch-all handler caught (a masked 500), and every 4xx a JSON object with a clear
``detail`` sentence.

Cost knobs inside the valid range (sampler steps, population sizes, waits) are clamped before sending so
that a run stays within CI's time on a 2-core CPU; values outside the valid range are sent as generated.
"""
from __future__ import annotations

import json
import logging
import os
import time

import pytest

pytest.importorskip("viser")
schemathesis = pytest.importorskip("schemathesis")
from fastapi.testclient import TestClient  # noqa: E402
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis.errors import Unsatisfiable  # noqa: E402

from server.app import create_app  # noqa: E402
from server.settings import Settings  # noqa: E402

EXAMPLES = int(os.environ.get("NWM_FUZZ_EXAMPLES", "10"))       # per operation and generation mode
BUDGET_S = float(os.environ.get("NWM_FUZZ_BUDGET_S", "35"))      # the whole fuzz run
# Streams that never end by design (the page follows them for the life of a tab).
ENDLESS = {("GET", "/api/workspaces/{wid}/events")}
# (field, largest value sent when the generated one is valid and larger, the schema's valid maximum)
CLAMPS = {"steps": (3, 1000), "n": (4, 240), "horizon": (3, 32), "iterations": (1, 10), "repeats": (1, 8),
          "topk": (2, 64), "wait_s": (3.0, 600.0), "size": (64, 1024)}
LIST_CLAMPS = {"poses": 8}


def _clamp(obj):
    if isinstance(obj, dict):
        out = {}
        for k, v in obj.items():
            if k in CLAMPS and isinstance(v, (int, float)) and not isinstance(v, bool):
                low, high = CLAMPS[k]
                out[k] = type(v)(low) if low < v <= high else v
            elif k in LIST_CLAMPS and isinstance(v, list) and len(v) > LIST_CLAMPS[k]:
                out[k] = v[:LIST_CLAMPS[k]]
            else:
                out[k] = _clamp(v)
        return out
    if isinstance(obj, list):
        return [_clamp(v) for v in obj]
    return obj


class Caught(logging.Handler):
    def __init__(self):
        super().__init__(logging.ERROR)
        self.records = []

    def emit(self, record):
        if record.getMessage().startswith("unexpected error"):
            self.records.append(f"{record.getMessage()}: {record.exc_info[1]!r}" if record.exc_info else
                                record.getMessage())


@pytest.fixture(scope="module")
def client(tmp_path_factory):
    app = create_app(Settings(untrained=True, data_dir=str(tmp_path_factory.mktemp("fuzz")), queue_size=64,
                              default_sampler_steps=2, max_samples=2, max_rollout_steps=8, job_timeout_s=10))
    with TestClient(app, raise_server_exceptions=False) as c:
        end = time.time() + 60
        while c.get("/api/ready").status_code != 200 and time.time() < end:
            time.sleep(0.05)
        yield c


def _send(client, case):
    kw = case.as_transport_kwargs(base_url="http://testserver")
    method, url = kw.pop("method"), kw.pop("url")
    for key in ("json", "params"):
        if key in kw and kw[key] is not None:
            kw[key] = _clamp(kw[key])
    if isinstance(kw.get("json"), (dict, list)):
        # strict JSON on the wire (no NaN): what a client library sends; NaN/inf bodies are tested by hand
        try:
            kw["content"] = json.dumps(kw.pop("json"), allow_nan=False).encode()
            kw.setdefault("headers", {})["content-type"] = "application/json"
        except ValueError:
            return None
    kw.pop("timeout", None)
    kw.pop("allow_redirects", None)
    kw.pop("follow_redirects", None)
    cookies = kw.pop("cookies", None)
    if cookies:   # per-request cookies are deprecated in httpx: send them as the header they are
        kw.setdefault("headers", {})["cookie"] = "; ".join(f"{k}={v}" for k, v in cookies.items())
    if isinstance(kw.get("data"), (bytes, str)):
        kw["content"] = kw.pop("data")
    kw = {k: v for k, v in kw.items() if k in ("headers", "params", "content", "data", "files")}
    return client.request(method, url, follow_redirects=False, **kw)


def test_fuzz_every_operation_no_5xx_and_clear_errors(client):
    spec = client.get("/openapi.json").json()
    schema = schemathesis.openapi.from_dict(spec)
    operations = [r.ok() for r in schema.get_all_operations()]
    assert len(operations) >= 40
    caught = Caught()
    logging.getLogger("nwm.server").addHandler(caught)
    stats = {"operations": 0, "requests": 0, "by_status": {}, "server_errors": [], "unclear": [], "skipped": []}
    deadline = time.monotonic() + BUDGET_S
    try:
        for op in operations:
            if (op.method.upper(), op.path) in ENDLESS:
                stats["skipped"].append(op.label)
                continue
            stats["operations"] += 1
            for mode in (schemathesis.GenerationMode.POSITIVE, schemathesis.GenerationMode.NEGATIVE):
                if time.monotonic() > deadline:
                    break

                @settings(max_examples=EXAMPLES, deadline=None, database=None, derandomize=True,
                          suppress_health_check=list(HealthCheck))
                @given(op.as_strategy(generation_mode=mode))
                def run(case):
                    if time.monotonic() > deadline:
                        return
                    r = _send(client, case)
                    if r is None:
                        return
                    stats["requests"] += 1
                    stats["by_status"][r.status_code] = stats["by_status"].get(r.status_code, 0) + 1
                    where = f"{op.label} [{mode.value}] -> {r.status_code}"
                    if r.status_code >= 500 and not (r.status_code == 503 and "retry-after" in r.headers):
                        stats["server_errors"].append(f"{where}: {r.text[:200]}")
                    if 400 <= r.status_code < 600:
                        try:
                            detail = r.json().get("detail")
                        except (ValueError, AttributeError):
                            detail = None
                        if not isinstance(detail, str) or len(detail.split()) < 2:
                            stats["unclear"].append(f"{where}: {r.text[:200]}")
                try:
                    run()
                except Unsatisfiable:
                    pass
    finally:
        logging.getLogger("nwm.server").removeHandler(caught)
    print(f"\nfuzz: {stats['operations']} operations, {stats['requests']} requests, statuses "
          f"{dict(sorted(stats['by_status'].items()))}, 5xx {sum(v for k, v in stats['by_status'].items() if k >= 500)}, "
          f"caught-by-catch-all {len(caught.records)}, skipped {stats['skipped']}, "
          f"budget {'hit' if time.monotonic() > deadline else 'not hit'}")
    assert stats["requests"] >= 200, stats
    assert not stats["server_errors"], stats["server_errors"][:10]
    assert not caught.records, caught.records[:10]
    assert not stats["unclear"], stats["unclear"][:10]
    assert client.get("/api/ready").status_code == 200   # the worker survived it all
