// Planning toward the goal: rank policy samples or plan with CEM (with the learned model or the oracle), under a
// constraint preset; the result shows as the energy bars, the ranking table and the fan on the minimap.
import { act } from "./readiness.js";
import { api } from "./api.js";
import * as charts from "./charts.js";
import { comparisonLine, otherWorldModel } from "./compare.js";
import { FormError, readField } from "./forms.js";
import { drawMinimapOverlay, zoneInfo } from "./minimap.js";
import { $, state } from "./page.js";
import { forgetCandidates, pickCandidate, planBusy, planSummary, showRankingTable } from "./ranking.js";
import { pushSettings } from "./rollout.js";

const say = (m) => {
  $("plan-info").textContent = m;
};
const REACH_MARGIN_M = 0.5; // a goal this much beyond the farthest sample is out of one plan's reach
const CLOSER_M = 0.05; // a plan that ends less than this nearer the goal than the start does not get closer

export async function loadPresets() {
  try {
    const p = await api("GET", "/api/planning/presets");
    $("preset").length = 1; // "none" stays; the server's presets follow it
    p.presets.forEach((x) => $("preset").add(new Option(x.label || x.name, x.name)));
  } catch (e) {
    say(e.message);
    $("rank").disabled = $("plan").disabled = true;
  }
}

$("goal-from-path").addEventListener("click", async () => {
  const p = state.path;
  if (!p || !p.poses.length) {
    say("draw a path first: its end becomes the goal");
    return;
  }
  const [x, y, yaw] = p.poses[p.poses.length - 1];
  await api("PATCH", `/api/workspaces/${state.ws}`, { goal: { x, y, yaw } }).then(
    () => say(`goal set at the path's end (${x.toFixed(2)}, ${y.toFixed(2)}): rank or plan toward it`),
    (e) => say(e.message),
  );
});

async function planRun(kind) {
  const t0 = performance.now(); // the click: what the person waits from
  try {
    const n = readField($("rank-n"));
    if (!(await pushSettings(say))) return;
    const body = { n, world_model: $("world-model").value }; // under the workspace's constraint (below)
    const j = await act("POST", `/api/planning/workspaces/${state.ws}/${kind}`, body, say);
    if (["queued", "running"].includes(j.status)) {
      state.planJob = { id: j.id, t0 };
      planBusy(true);
    }
    say(`${kind}: position ${j.position}, ETA ${(j.eta_s || 0).toFixed(1)} s…`);
  } catch (e) {
    say(e instanceof FormError ? `Not sent: ${e.message}` : e.message);
  }
}
// The constraint is the workspace's, so the page and the scene show and plan with the same one.
$("preset").addEventListener("change", () =>
  api("PATCH", `/api/workspaces/${state.ws}`, { preset: $("preset").value || null }).catch((e) => say(e.message)),
);
["rank", "plan"].forEach((kind) => $(kind).addEventListener("click", () => planRun(kind)));
$("plan-cancel").addEventListener("click", () => {
  if (state.planJob) api("DELETE", `/api/jobs/${state.planJob.id}`).catch(() => {});
});

// Every client's jobs on this workspace (the scene's too) keep the buttons honest.
export async function onPlanEvent(type, d) {
  if (type === "plan_started") {
    planBusy(true);
    return;
  }
  if (type === "plan_progress") {
    say(`CEM iteration ${d.iteration + 1}: best energy ${Number(d.best).toFixed(3)}`);
    return;
  }
  const took = state.planJob ? (performance.now() - state.planJob.t0) / 1000 : null;
  state.planJob = null;
  planBusy(false);
  if (type === "plan_failed") {
    say(`planning ${d.status}: ${d.error || "no result"}`);
    return;
  }
  const r = await api("GET", `/api/planning/results/${d.plan_id}`);
  const here = state.wsState.world;
  if (r.world.family !== here.family || r.world.seed !== here.seed) return; // the map changed while it was fetched
  state.other = otherWorldModel(r, state.plan, state.other);
  state.plan = r;
  state.selected = null;
  state.planSeq = d.seq;
  say(planSummary(r, took) + comparisonLine(state.other) + (beyondReach(r) || noneCloser(r)));
  charts.drawEnergyBars($("energy-bars"), state.plan);
  drawMinimapOverlay();
  zoneInfo();
  forgetCandidates();
  showRankingTable($("ranking-table"), r, (i) => selectCandidate(i));
}

// A goal farther than any of the policy's samples reach is a goal for closed-loop navigation: say so, offer it.
function beyondReach(r) {
  const far = Math.hypot(r.goal[0] - r.start[0], r.goal[1] - r.start[1]);
  const reach = Math.max(
    ...r.candidates.map((c) => Math.hypot(c.poses.at(-1)[0] - r.start[0], c.poses.at(-1)[1] - r.start[1])),
  );
  const beyond = far > reach + REACH_MARGIN_M;
  $("navigate").classList.toggle("suggested", beyond);
  return beyond
    ? ` · the goal is ${far.toFixed(1)} m away and the policy's samples reach at most ${reach.toFixed(1)} m:` +
        " no plan of one horizon gets there; Navigate drives there closed loop"
    : "";
}

// Every sample ends farther from the goal than the start is (a goal too near, or off to a side the samples do not
// go): no plan improves on standing still, and the ranking's best is only the least bad.
function noneCloser(r) {
  const toGoal = (p) => Math.hypot(r.goal[0] - p[0], r.goal[1] - p[1]);
  const now = toGoal(r.start);
  const best = Math.min(...r.candidates.map((c) => toGoal(c.poses.at(-1))));
  return best >= now - CLOSER_M
    ? ` · no candidate ends closer to the goal than the start (${now.toFixed(2)} m; the best ${best.toFixed(2)} m):` +
        " none improves on standing still; more samples, a start facing the goal or Navigate may"
    : "";
}

function selectCandidate(i) {
  state.selected = i;
  drawMinimapOverlay();
  pickCandidate(state.ws, state.plan, i, say);
}

// The workspace left the plan behind (a new map, a dataset start): so do its views here.
export function forgetPlan() {
  state.plan = state.selected = state.other = null;
  say("");
  forgetCandidates();
  zoneInfo();
  const bars = $("energy-bars");
  bars.getContext("2d").clearRect(0, 0, bars.width, bars.height);
}

// Click a bar: roll that candidate out.
$("energy-bars").addEventListener("click", async (ev) => {
  const r = state.plan;
  if (!r) return;
  const c = ev.target,
    rect = c.getBoundingClientRect(),
    x = ((ev.clientX - rect.left) * c.width) / rect.width;
  const es = r.candidates.map((k) => k.energy),
    n = es.length,
    bw = (c.width - 20) / n;
  const order = es.map((e, i) => i).sort((a, b) => (es[a] ?? 1e30) - (es[b] ?? 1e30));
  const rank = Math.floor((x - 10) / bw);
  if (rank < 0 || rank >= n) return;
  const i = order[rank];
  try {
    await api("POST", `/api/planning/workspaces/${state.ws}/candidates/${i}/rollout?plan_id=${r.id}`);
    selectCandidate(i);
    say(
      `rolling out candidate #${i} (rank ${rank + 1}, energy ${es[i] === null ? "inf" : es[i].toFixed(3)}); ` +
        "your drawn path stays as it is (the button below makes the candidate the path)",
    );
  } catch (e) {
    say(e.message);
  }
});
