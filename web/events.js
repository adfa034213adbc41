// The workspace's event stream (SSE): whatever changes it, this page, another tab or the 3D scene, shows here.
import { loadAB } from "./ab.js";
import { api } from "./api.js";
import { modelSwitched, showSwitching } from "./models.js";
import { $, state, toast } from "./page.js";
import { onNavigateEvent } from "./navigation.js";
import { onPlanEvent } from "./planning.js";
import { loadRollout, selectFrame } from "./rollout.js";
import { refreshSessions } from "./sessions.js";
import { refreshWorkspace } from "./workspace.js";

const WORKSPACE_EVENTS = ["world", "start", "waypoints", "settings", "goal", "forbidden", "source", "preset"];
const PLAN_EVENTS = ["plan_started", "rank_done", "plan_done", "plan_progress", "plan_failed"];
const NAVIGATE_EVENTS = ["navigate_started", "navigate_step", "navigate_done", "navigate_failed"];

const tell = (what, body) => api("POST", `/api/workspaces/${state.ws}/${what}`, body).catch(() => {});

async function onRolloutDone(d) {
  $("progress").value = 1;
  $("job-info").textContent = ""; // its queue position and ETA are over
  $("cancel").disabled = true;
  const f = state.pendingFrame || 0;
  state.pendingFrame = 0;
  await loadRollout(d.rollout_id, f);
  if (f) tell("frame", { frame: f });
  requestAnimationFrame(() => setTimeout(() => tell("shown", { rollout_id: d.rollout_id }))); // painted: the scene draws it now
}

// lostConnection(): told when the stream drops (the browser reconnects it by itself).
export function followEvents(lostConnection) {
  const es = new EventSource(`/api/workspaces/${state.ws}/events`);
  state.es = es;
  es.addEventListener("error", () => lostConnection());
  const on = (type, handle) => es.addEventListener(type, (e) => handle(JSON.parse(e.data)));
  let refreshTimer = null;
  const soon = () => {
    clearTimeout(refreshTimer);
    refreshTimer = setTimeout(() => refreshWorkspace().catch(() => {}), 80);
  };
  WORKSPACE_EVENTS.forEach((t) => es.addEventListener(t, soon));
  es.addEventListener("settings", () => {
    state.pushed = null; // changed elsewhere: send the page's again
  });
  ["world", "start"].forEach((type) =>
    es.addEventListener(type, () => {
      state.drive = null; // the server drives from the new start
    }),
  );
  on("world", (d) => {
    // a new map or start forgets what belonged to the last one: say what, rather than drop it silently
    if (d.cleared && d.cleared.length)
      toast(`New start: cleared ${d.cleared.join(", ")} (they belonged to the last one)`);
  });
  on("model_switching", (d) => showSwitching(d.name));
  es.addEventListener("model", () => modelSwitched());
  on("ab_done", (d) => loadAB(d.ab_id));
  on("ab_failed", (d) => {
    $("ab-info").textContent = `A/B ${d.status}: ${d.error}`;
  });
  on("rollout_started", (d) => {
    state.expected = d.n;
    $("progress").value = 0;
    $("cancel").disabled = false;
    toast(`rolling out ${d.n} predictions, seed ${d.seed}…`);
  });
  on("rollout_frame", (d) => {
    $("progress").value = (d.step + 1) / (state.expected || 1);
  });
  on("rollout_progress", (d) => {
    // a slow model (seconds a frame) says how far into the frame its denoising is
    $("progress").value = d.progress;
    $("job-info").textContent = d.message;
  });
  on("rollout_done", onRolloutDone);
  on("rollout_failed", (d) => {
    $("cancel").disabled = true;
    $("job-info").textContent = "";
    toast(`rollout ${d.status}: ${d.error}`, true);
  });
  on("frame", (d) => selectFrame(d.frame, false));
  es.addEventListener("session_saved", () => refreshSessions());
  PLAN_EVENTS.forEach((t) => on(t, (d) => onPlanEvent(t, d)));
  NAVIGATE_EVENTS.forEach((t) => on(t, (d) => onNavigateEvent(t, d)));
}
