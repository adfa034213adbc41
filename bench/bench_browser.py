"""The explorer's latency where the user is: the real page in headless Chromium (issue 22).

Starts ``nwm serve --compile --shipped embedded-ti`` (what ``make serve`` runs) in a subprocess on 127.0.0.1,
times cold start -> ``/api/ready``, opens the page (1366x768) with the viser scene, then times, each a few
times (median, min, max):

- live drive: a drive key held for ``--hold-s``, its keydown repeated at 30 Hz (a keyboard's auto-repeat)
  from a page timer, and again as Playwright's trusted key events; the figure is ``load`` events of the
  drive view's image (a new frame decoded) per second;
- rollout of 8: a path of 8 predictions, click "Roll out" -> every imagined frame of the new rollout is
  decoded in the page (an ``img`` of its URL, ``complete`` with a width), then two paints;
- rank 16: a goal at the end of the path, click "Rank samples" (16) -> the page has the ranking's JSON and
  has painted twice since (it draws the energy bars and the minimap fan in the task that receives it);
- CEM with the page's defaults: click "Plan (CEM)" -> the same, for the plan;
- navigate: a goal 4-8 m of path away, click "Navigate to the goal" -> the page's clock at each plan's seen
  frame; the figure is the time between two (a closed-loop step as the page shows it);
- idle: the cores Chromium and the server take over ``--idle-s`` with nothing moving, after the scene loads
  and after the actions (frustums and fan in it); then drive and idle again with the scene's iframe emptied,
  which says what the 3D scene costs. The page's main-thread long tasks (which delay input) go with each.

The server side of each action comes from the API (the job's queue wait and run time, ``/api/jobs/{id}``,
and the result's own timing) and the page's phases from its own clock (fetches wrapped before app.js
loads: app.js is a module, its state out of reach). Chromium is Debian's, software WebGL.

    nice -n 5 .venv/bin/python bench/bench_browser.py --out bench/results/browser.json
"""
from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT), str(ROOT / "tests")]

from bench.browser_processes import Server, StepTimeout, chromium_pids, cpu_ticks, descendants, wait_until  # noqa: E402
from bench.costs import MachineLoad, write_result  # noqa: E402
from chromium import CHROMIUM, LAUNCH_ARGS, launch  # noqa: E402  (the browser tests' launcher: one owner)

TARGETS = {  # issue 22, in the page on this 2-core CPU (medians); idle: "keep the scene from eating a core" (the
    # larger of the two idles with the scene open; the bound is this bench's reading of it)
    # a held key drives at the world's speed since issue 39: one step per frame of world time, 4 Hz at k = 1
    "live_drive_updates_per_s": (">=", 3.8),
    "rollout_8_s": ("<=", 1.0),
    "rollout_8_meter_s": ("<=", 1.5),   # issue 40: with the meter on (its box: the calibrated S, 2 for embedded-ti)
    "rollout_8_meter_s4_s": ("<=", 1.5),   # issue 40's S = 4, which the validation world found no better than 2
    "rank_16_s": ("<=", 3.0),
    "cem_defaults_s": ("<=", 8.0),
    "idle_chromium_cores": ("<=", 0.10),
    "navigate_step_s": ("<=", 1.0),   # issue 39: a closed-loop step at the defaults, seen in the page
    "first_start_ready_s": ("<=", 30.0),   # issue 35: `nwm serve --compile` -> /api/ready 200 (with --fresh-kernels)
}
# Every fetch of the page, timed in the page; what each timed action needs of a response is kept with its call.
FETCH_PROBE = r"""
window.__bench = { calls: [], loads: [], keydowns: [], longtasks: [] };
document.addEventListener("keydown", () => window.__bench.keydowns.push(performance.now()), true);
// Tasks over 50 ms on the page's main thread (the scene's same-origin iframe shares it): what delays input.
new PerformanceObserver((l) => l.getEntries().forEach((e) => window.__bench.longtasks.push([e.startTime, e.duration])))
  .observe({ entryTypes: ["longtask"] });
window.__bench.busy = (a, b) => window.__bench.longtasks.reduce((sum, [t, d]) =>
  sum + Math.max(0, Math.min(t + d, b) - Math.max(t, a)), 0) / (b - a);
const KEEP = [
  [/\/api\/drive\/step$/, (d) => ({ latency_ms: d.latency_ms, compute_ms: d.compute_ms })],
  [/\/api\/workspaces\/[^/]+\/path$/, (d) => ({ predictions: d.predictions })],
  [/\/api\/rollouts\/[^/]+$/, (d) => ({ id: d.id, n_predictions: d.n_predictions, pred: d.images.pred, timing: d.timing })],
  [/\/api\/planning\/results\/[^/]+$/, (d) => ({ id: d.id, kind: d.kind, n: d.n, horizon: d.horizon, timing: d.timing,
                                                 settings: d.settings, candidates: d.candidates.length })],
  [/\/api\/(workspaces\/[^/]+\/rollout|planning\/workspaces\/[^/]+\/(rank|plan))$/, (d) => ({ id: d.id, cached: d.cached })],
];
const pageFetch = window.fetch;
window.fetch = async function (input, init) {
  const url = new URL(typeof input === "string" ? input : input.url, location.href).pathname;
  const rec = { url, method: (init && init.method) || "GET", t0: performance.now() };
  const r = await pageFetch.apply(this, arguments);
  rec.t1 = performance.now(); rec.status = r.status;
  const keep = KEEP.find(([re]) => re.test(url));
  if (keep && r.ok) r.clone().json().then((d) => { Object.assign(rec, keep[1](d)); rec.t_json = performance.now();
    window.__bench.calls.push(rec); }).catch(() => window.__bench.calls.push(rec));
  else window.__bench.calls.push(rec);
  return r;
};
window.__bench.latest = (pattern) => { const re = new RegExp(pattern), calls = window.__bench.calls;
  for (let i = calls.length - 1; i >= 0; i--) if (calls[i].t_json !== undefined && re.test(calls[i].url)) return calls[i];
  return null; };
"""


def stats(values) -> dict:
    values = [v for v in values if v is not None]
    if not values:
        return {"median": None, "min": None, "max": None, "n": 0}
    return {"median": round(statistics.median(values), 3), "min": round(min(values), 3),
            "max": round(max(values), 3), "n": len(values)}


def verdict(name: str, value) -> dict:
    op, target = TARGETS[name]
    met = None if value is None else (value >= target if op == ">=" else value <= target)
    return {"value": value, "target": f"{op} {target}", "meets_target": met}


def idle_cpu(page, server: Server, seconds: float) -> dict:
    """Cores used by Chromium and by the server over ``seconds`` with nothing moving (one core = 1.0), and
    the share of the page's main thread spent in long tasks meanwhile."""
    browser, srv = chromium_pids(), descendants(server.proc.pid)
    a = page.evaluate("performance.now()")
    b0, s0, t0 = cpu_ticks(browser), cpu_ticks(srv), time.time()
    time.sleep(seconds)
    b1, s1, dt = cpu_ticks(browser), cpu_ticks(srv), time.time() - t0
    hz = os.sysconf("SC_CLK_TCK")
    return {"seconds": round(dt, 1), "chromium_processes": len(browser),
            "chromium_cores": round((b1 - b0) / hz / dt, 3), "server_cores": round((s1 - s0) / hz / dt, 3),
            "main_thread_in_long_tasks": round(page.evaluate("(a) => window.__bench.busy(a, performance.now())", a), 3),
            "loadavg_1min": round(os.getloadavg()[0], 2)}


# ------------------------------------------------------------------------------------------ the page
def open_page(p, server: Server, timeout_s: float):
    """The page, once it has its workspace, has seen the model ready and drawn its path, and the scene's
    canvas is up; (browser, page, seconds from navigation to the scene, workspace id)."""
    browser = launch(p)
    page = browser.new_page(viewport={"width": 1366, "height": 768})
    page.set_default_timeout(timeout_s * 1000)
    page.add_init_script(FETCH_PROBE)
    t0 = time.time()
    page.goto(server.url + "/")
    wait_page(page, """() => sessionStorage.getItem('nwm-ws') &&
        window.__bench.calls.some(c => c.url === '/api/ready' && c.status === 200) &&
        window.__bench.calls.some(c => c.url.endsWith('/path'))""", None, timeout_s, "page load (workspace, readiness, path)")
    wait_until(lambda: page.frame_locator("iframe").first.locator("canvas").count(), timeout_s, "scene canvas", 0.2)
    scene_s = round(time.time() - t0, 2)
    _close_webgl_notice(page)
    return browser, page, scene_s, page.evaluate("sessionStorage.getItem('nwm-ws')")


def _close_webgl_notice(page, wait_s: float = 20.0):
    """viser's "Software WebGL rendering detected" notice never closes by itself and covers the scene."""
    end = time.time() + wait_s
    while time.time() < end:
        inner = next((f for f in page.frames if "/viser/" in f.url), None)
        if inner is not None and inner.evaluate("""() => { let k = 0;
                document.querySelectorAll('.mantine-Notification-root').forEach(n => {
                  if (n.textContent.includes('Software WebGL')) { n.remove(); k++; } }); return k; }"""):
            return
        time.sleep(0.5)


def wait_page(page, expression: str, arg, timeout_s: float, step: str):
    try:
        page.wait_for_function(expression, arg=arg, polling=20, timeout=timeout_s * 1000)
    except Exception as e:  # noqa: BLE001
        raise StepTimeout(f"step '{step}' timed out after {timeout_s:.0f} s: {str(e).splitlines()[0]}") from None


def click(page, selector: str, name: str):
    """Click a control by id, else by its visible name (the page's ids may change)."""
    loc = page.locator(selector)
    (loc if loc.count() else page.get_by_role("button", name=name)).first.click()


def latest(page, pattern: str):   # the page's latest kept response whose path matches, else None
    return page.evaluate("(p) => window.__bench.latest(p)", pattern)


def hold_key(page, key: str, hold_s: float, how: str) -> tuple[float, float]:
    """Hold ``key`` for ``hold_s``, its keydown repeated at 30 Hz as a keyboard's auto-repeat: ``in_page``
    dispatches the repeats from a page timer (as the OS queues them: none waits for the last to be handled);
    ``playwright`` sends trusted key events, each one waiting for the page to take it. The page's clock at
    the press and at the release."""
    if how == "in_page":
        t_start = page.evaluate("""(key) => { window.__bench.repeat = setInterval(() => document.dispatchEvent(
            new KeyboardEvent('keydown', { key, repeat: true, bubbles: true })), 1000 / 30); return performance.now(); }""", key)
        time.sleep(hold_s)
        return t_start, page.evaluate("() => { clearInterval(window.__bench.repeat); return performance.now(); }")
    t_start, end = page.evaluate("performance.now()"), time.time() + hold_s
    while time.time() < end:
        page.keyboard.down(key)
        time.sleep(1 / 30)
    page.keyboard.up(key)
    return t_start, page.evaluate("performance.now()")


def live_drive(page, hold_s: float, repeats: int, timeout_s: float, ways=("in_page", "playwright")) -> dict:
    page.evaluate("""() => { const img = document.getElementById('drive-pred') || document.querySelector('.drive-view img');
        img.scrollIntoView({ block: 'center' });
        if (!window.__bench.watching) img.addEventListener('load', () => window.__bench.loads.push(performance.now()));
        window.__bench.watching = true;
        document.activeElement && document.activeElement.blur(); }""")
    page.keyboard.press("j")  # the first step resets the drive at the start pose
    wait_page(page, "() => window.__bench.loads.length > 0", None, timeout_s, "first live-drive frame")
    out = {"key": "j (turn left in place: never leaves the map)"}
    for how in ways:
        runs = []
        for _ in range(repeats):
            time.sleep(1.0)
            n_calls = page.evaluate("window.__bench.calls.length")
            t_start, t_end = hold_key(page, "j", hold_s, how)
            r = page.evaluate("""([a, b, n]) => ({ loads: window.__bench.loads.filter(t => t >= a && t <= b).length,
                keydowns: window.__bench.keydowns.filter(t => t >= a && t <= b).length, busy: window.__bench.busy(a, b),
                steps: window.__bench.calls.slice(n).filter(c => c.url === '/api/drive/step') })""", [t_start, t_end, n_calls])
            steps, held = r["steps"], (t_end - t_start) / 1000
            runs.append({"hold_s": round(held, 2), "image_updates": r["loads"], "updates_per_s": round(r["loads"] / held, 2),
                         "keydowns_per_s": round(r["keydowns"] / held, 1), "requests": len(steps),
                         "main_thread_in_long_tasks": round(r["busy"], 3),
                         "errors": sum(1 for c in steps if c["status"] != 200),
                         "answer_to_next_request_ms": stats(b["t0"] - a["t_json"] for a, b in zip(steps, steps[1:])
                                                            if a.get("t_json") is not None),
                         "round_trip_ms": stats(c["t1"] - c["t0"] for c in steps),
                         "server_latency_ms": stats(c.get("latency_ms") for c in steps),
                         "model_compute_ms": stats(c.get("compute_ms") for c in steps)})
        out[how] = {"runs": runs, "updates_per_s": stats(r["updates_per_s"] for r in runs)}
    out["updates_per_s"] = out["in_page"]["updates_per_s"]
    return out


def path_of_8(page, server: Server, wid: str, timeout_s: float) -> dict:
    """Waypoints (through the API, as the scene's ground clicks add them) for a path of 8 predictions."""
    ws = server.api("GET", f"/api/workspaces/{wid}")
    sx, sy, yaw = ws["start"]["x"], ws["start"]["y"], ws["start"]["yaw"]
    dist, path = 2.0, None
    for _ in range(6):
        server.api("DELETE", f"/api/workspaces/{wid}/waypoints")
        server.api("POST", f"/api/workspaces/{wid}/waypoints", {"x": sx + dist * math.cos(yaw), "y": sy + dist * math.sin(yaw)})
        path = server.api("GET", f"/api/workspaces/{wid}/path")
        if path["predictions"] == 8:
            break
        dist *= 8 / max(path["predictions"], 1)
    if path["predictions"] != 8:
        raise RuntimeError(f"could not draw a path of 8 predictions (got {path['predictions']})")
    wait_page(page, "() => (window.__bench.latest('/path$') || {}).predictions === 8", None, timeout_s,
              "the page shows the path")
    return path


def timed_action(page, server: Server, button: tuple[str, str], done_js: str, arg, patterns: tuple[str, str],
                 timeout_s: float, step: str) -> dict:
    """Click ``button`` (selector, name); time it until ``done_js(arg)`` holds in the page and the page has
    painted twice since (what the page draws on a result it draws in the task that receives it). The phases
    come from the page's own clock: click -> job POST sent, the POST, -> result GET sent (the server's job and
    the event that says it is done), the result GET, -> shown (images fetched and decoded, drawing)."""
    t_click = page.evaluate("performance.now()")
    t0 = time.perf_counter()
    click(page, *button)
    wait_page(page, done_js, arg, timeout_s, step)
    t_shown = page.evaluate("() => new Promise(r => requestAnimationFrame(() => requestAnimationFrame(() => r(performance.now()))))")
    seconds = time.perf_counter() - t0
    post, result = (latest(page, pattern) or {} for pattern in patterns)
    ms = lambda a, b: round(b - a, 1) if a is not None and b is not None else None
    phases = {"click_to_post_sent": ms(t_click, post.get("t0")), "post_round_trip": ms(post.get("t0"), post.get("t1")),
              "post_answered_to_result_get": ms(post.get("t1"), result.get("t0")),
              "result_get": ms(result.get("t0"), result.get("t_json")), "result_to_shown": ms(result.get("t_json"), t_shown)}
    return {"click_to_shown_s": round(seconds, 3), "page_phases_ms": phases, "job": server.job_times(post.get("id")),
            "cached": post.get("cached")}


ROLLOUTS, RESULTS = "^/api/rollouts/[^/]+$", "^/api/planning/results/[^/]+$"
ROLLOUT_SHOWN = """(prev) => { const r = window.__bench.latest('%s'); if (!r || r.id === prev) return false;
  const shown = new Set([...document.images].filter(i => i.complete && i.naturalWidth > 0).map(i => i.src));
  return r.pred.length === r.n_predictions && r.pred.every(u => shown.has(new URL(u, location.href).href)); }""" % ROLLOUTS
PLAN_SHOWN = "([prev, kind]) => { const r = window.__bench.latest('%s'); return r && r.id !== prev && r.kind === kind; }" % RESULTS


ACTIONS = {  # button (id, its name), shown when, its argument from the last result's id, job POST, result GET
    "rollout_8": (("#rollout", "Roll out"), ROLLOUT_SHOWN, lambda prev: prev, r"/rollout$", ROLLOUTS),
    # issue 40: the same with the hallucination meter on (the calibrated S), then at 4 samples
    "rollout_8_meter": (("#rollout", "Roll out"), ROLLOUT_SHOWN, lambda prev: prev, r"/rollout$", ROLLOUTS),
    "rollout_8_meter_s4": (("#rollout", "Roll out"), ROLLOUT_SHOWN, lambda prev: prev, r"/rollout$", ROLLOUTS),
    "rank_16": (("#rank", "Rank samples"), PLAN_SHOWN, lambda prev: [prev, "rank"], r"/workspaces/[^/]+/rank$", RESULTS),
    "cem_defaults": (("#plan", "Plan (CEM)"), PLAN_SHOWN, lambda prev: [prev, "plan"], r"/workspaces/[^/]+/plan$", RESULTS),
}


def repeated(page, server: Server, name: str, repeats: int, timeout_s: float) -> dict:
    button, shown, arg, post, result = ACTIONS[name]
    runs = []
    for _ in range(repeats):
        wait_quiet(page, timeout_s)
        prev = (latest(page, result) or {}).get("id")
        run = timed_action(page, server, button, shown, arg(prev), (post, result), timeout_s, f"{name}: click -> shown")
        r = latest(page, result)
        run.update({k: r[k] for k in ("timing", "n_predictions", "n", "horizon", "candidates", "settings") if k in r})
        runs.append(run)
    return {"runs": runs, "click_to_shown_s": stats(r["click_to_shown_s"] for r in runs)}


QUIET_MS = 500


def wait_quiet(page, timeout_s: float) -> None:
    """Until the page's main thread has run no long task for QUIET_MS (the scene's drawing of the last result
    included), so that each click starts from a page at rest, as a person's next click would."""
    time.sleep(QUIET_MS / 1000)
    wait_page(page, """(quiet) => { const l = window.__bench.longtasks, last = l.length ? l[l.length - 1] : [0, 0];
        return performance.now() - (last[0] + last[1]) >= quiet; }""", QUIET_MS, timeout_s, "the page at rest")


def set_goal_at_path_end(page, server: Server, wid: str, timeout_s: float):
    path = server.api("GET", f"/api/workspaces/{wid}/path")
    x, y, yaw = path["poses"][-1]
    t = page.evaluate("performance.now()")
    server.api("PATCH", f"/api/workspaces/{wid}", {"goal": {"x": x, "y": y, "yaw": yaw}})
    wait_page(page, "([t, url]) => window.__bench.calls.some(c => c.url === url && c.method === 'GET' && c.t0 > t)",
              [t, f"/api/workspaces/{wid}"], timeout_s, "the page fetches the workspace with its goal")
    if page.locator("#rank-n").count():
        page.locator("#rank-n").fill("16")


def far_goal(ws: dict) -> dict:
    """A free goal 4-8 m of path from the workspace's start (nwm.planning.route), facing along its last leg."""
    import numpy as np

    from nwm.planning.route import make_route
    from nwm.worlds import make_map
    world_map = make_map(ws["world"]["family"], ws["world"]["seed"])
    start = np.array([ws["start"]["x"], ws["start"]["y"], ws["start"]["yaw"]])
    rng = np.random.default_rng(0)
    for goal in world_map.sample_free_poses(200, rng, clearance=0.6):
        try:
            if 4.0 <= make_route(world_map, start, goal, 1.0).length <= 8.0:
                return {"x": float(goal[0]), "y": float(goal[1]), "yaw": float(goal[2])}
        except ValueError:
            continue
    raise RuntimeError("no goal 4-8 m of path from the start")


def navigate(page, server: Server, wid: str, timeout_s: float, plans: int) -> dict:
    """Click Navigate (the page's default planner) toward a far goal; the page's clock at each plan's seen frame
    (the step as the page shows it), for ``plans`` plans or to the end; then cancel what is left."""
    server.api("PATCH", f"/api/workspaces/{wid}", {"goal": far_goal(server.api("GET", f"/api/workspaces/{wid}"))})
    wait_quiet(page, timeout_s)
    t_click = page.evaluate("""() => { window.__bench.seen = []; new MutationObserver(() =>
        window.__bench.seen.push(performance.now())).observe(document.getElementById('nav-seen'), { childList: true });
        return performance.now(); }""")
    click(page, "#navigate", "Navigate to the goal")
    wait_page(page, """(n) => window.__bench.seen.length >= n ||
        /reached the goal|did not reach/.test(document.getElementById('nav-info').textContent)""", plans,
              timeout_s * 4, "navigate: plans shown")
    seen = page.evaluate("window.__bench.seen")
    if page.locator("#nav-cancel").is_enabled():
        page.locator("#nav-cancel").click()
    steps = [(b - a) / 1000 for a, b in zip(seen, seen[1:])]
    return {"planner": page.locator("#nav-planner").input_value(), "plans_shown": len(seen),
            "click_to_first_s": round((seen[0] - t_click) / 1000, 3) if seen else None,
            "step_s": stats(steps), "info": page.locator("#nav-info").text_content()}


def run_page(server: Server, args, out: dict, loads: list):
    from playwright.sync_api import sync_playwright
    with sync_playwright() as p:
        browser, page, out["page"]["load_to_scene_s"], wid = open_page(p, server, args.step_timeout)
        try:
            out["settings"]["workspace_settings"] = server.api("GET", f"/api/workspaces/{wid}")["settings"]
            time.sleep(3.0)
            out["idle"] = {"scene_only": idle_cpu(page, server, args.idle_s)}
            loads.append(("live_drive", os.getloadavg()[0]))
            out["live_drive"] = live_drive(page, args.hold_s, args.repeats, args.step_timeout)
            path = path_of_8(page, server, wid, args.step_timeout)
            out["settings"]["path"] = {"predictions": path["predictions"], "cost_s_estimate": path.get("cost_s")}
            for name in ACTIONS:
                if name == "rollout_8_meter":   # the box: the calibrated S
                    page.locator("#meter").check()
                    out["settings"]["meter_samples"] = int(page.locator("#samples").input_value())
                if name == "rollout_8_meter_s4":
                    page.locator("#samples").fill("4")
                    page.locator("#samples").dispatch_event("change")
                if name == "rank_16":
                    page.locator("#meter").uncheck()
                    set_goal_at_path_end(page, server, wid, args.step_timeout)
                if name == "cem_defaults":  # the page's own population, not the 16 ranked above
                    page.evaluate("() => { const f = document.getElementById('rank-n'); f.value = f.defaultValue; }")
                loads.append((name, os.getloadavg()[0]))
                out[name] = repeated(page, server, name, args.repeats, args.step_timeout)
            loads.append(("navigate", os.getloadavg()[0]))
            out["navigate"] = navigate(page, server, wid, args.step_timeout, args.navigate_plans)
            time.sleep(3.0)
            out["idle"]["after_actions"] = idle_cpu(page, server, args.idle_s)
            # the same with the scene's iframe emptied: how much of each figure the 3D scene costs
            page.evaluate("() => { const f = document.getElementById('scene') || document.querySelector('iframe'); f.src = 'about:blank'; }")
            time.sleep(2.0)
            out["idle"]["without_scene"] = idle_cpu(page, server, args.idle_s)
            out["live_drive_without_scene"] = live_drive(page, args.hold_s, 1, args.step_timeout, ("in_page",))
        finally:
            browser.close()


def summary(out: dict) -> dict:
    figures = {"live_drive_updates_per_s": (out.get("live_drive") or {}).get("updates_per_s", {}).get("median"),
               "idle_chromium_cores": max((v["chromium_cores"] for k, v in out.get("idle", {}).items()
                                           if k != "without_scene"), default=None)}
    for name in ACTIONS:
        figures[name + "_s"] = (out.get(name) or {}).get("click_to_shown_s", {}).get("median")
    figures["navigate_step_s"] = (out.get("navigate") or {}).get("step_s", {}).get("median")
    figures["first_start_ready_s"] = (out.get("cold_start") or {}).get("process_to_ready_s")
    return {name: verdict(name, value) for name, value in figures.items()}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(ROOT / "bench" / "results" / "browser.json"))
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--hold-s", type=float, default=5.0, help="seconds a drive key is held")
    ap.add_argument("--idle-s", type=float, default=10.0, help="seconds of idle CPU sampling")
    ap.add_argument("--navigate-plans", type=int, default=12, help="closed-loop plans timed in the page")
    ap.add_argument("--ready-timeout", type=float, default=360.0, help="cold start -> ready limit (compile)")
    ap.add_argument("--no-compile", action="store_true", help="the eager model (to try the bench quickly; "
                    "not what `make serve` runs)")
    ap.add_argument("--step-timeout", type=float, default=90.0, help="limit of each timed step in the page")
    ap.add_argument("--fresh-kernels", action="store_true", help="start the server with an empty compiler cache "
                    "(a first start on a machine; without it, later starts reuse the kernels the last one built)")
    args = ap.parse_args(argv)
    if not Path(CHROMIUM).exists():
        print(f"{CHROMIUM} is absent: apt-get install -y chromium (Debian's package)", file=sys.stderr)
        return 2
    load, loads = MachineLoad(), [("start", os.getloadavg()[0])]
    out = {"bench": "browser", "what": __doc__.split("\n\n")[0], "targets": {k: f"{op} {v}" for k, (op, v) in TARGETS.items()},
           "settings": {"viewport": "1366x768", "chromium": CHROMIUM, "launch_args": LAUNCH_ARGS, "repeats": args.repeats,
                        "hold_s": args.hold_s, "idle_s": args.idle_s, "compile": not args.no_compile,
                        "fresh_kernels": args.fresh_kernels}, "page": {}}
    error = None
    with tempfile.TemporaryDirectory(prefix="bench-browser-") as data_dir:
        server = Server(data_dir, compile_model=not args.no_compile,
                        kernel_cache=tempfile.mkdtemp(dir=data_dir) if args.fresh_kernels else None)
        try:
            server.wait_ready(args.ready_timeout)
            server.wait_compiled(args.ready_timeout)
            out["settings"]["server_command"] = " ".join(server.cmd[1:]).replace(data_dir, "<tmp>")
            out["cold_start"] = {"process_to_url_s": server.url_s, "process_to_ready_s": server.ready_s,
                                 "process_to_graphs_built_s": server.compiled_s, "model": server.ready.get("model")}
            run_page(server, args, out, loads)
        except (StepTimeout, RuntimeError) as e:
            error = str(e)
            print(f"bench_browser: {error}", file=sys.stderr)
            out["server_output_tail"], out["server_last_ready"] = server.lines[-20:], server.last_ready
        finally:
            server.stop()
    out["error"] = error
    out["machine_load"] = {**load.stop(), "loadavg_1min_by_step": {k: round(v, 2) for k, v in loads},
                           "idle_machine": max(v for _, v in loads) <= 0.5}
    out["summary"] = summary(out)
    print(json.dumps(out["summary"], indent=1))
    print(f"wrote {write_result(args.out, out)}")
    return 1 if error else 0


if __name__ == "__main__":
    sys.exit(main())
