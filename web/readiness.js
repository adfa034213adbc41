// The model host's start-up and the job queue, as the header's badges and the buttons show them.
import { api, followReadiness } from "./api.js";
import { refreshModel } from "./models.js";
import { $, state } from "./page.js";
import { refreshPath } from "./workspace.js";

// Live drive answers key presses at once, so it waits for the model; the queued actions may be clicked early:
// their request waits for the model by itself (see act()).
const LIVE_BUTTONS = () => [...document.querySelectorAll(".drive-keys button")];
const QUEUED_BUTTONS = ["rollout", "ab-run", "rank", "plan", "ds-replay", "navigate"];

export function showReadiness(r) {
  const was = state.ready;
  state.ready = r;
  const badge = $("ready-badge");
  const failed = ["failed", "stopped", "unreachable"].includes(r.phase);
  badge.textContent = r.ready ? (r.speeding_up ? "ready · speeding up" : "ready") : r.message;
  badge.className = "badge " + (r.ready ? "ok" : failed ? "err" : "busy");
  badge.title = r.message;
  LIVE_BUTTONS().forEach((b) => {
    b.disabled = !r.ready;
    b.title = r.ready ? "" : `Not yet: ${r.message}`;
  });
  QUEUED_BUTTONS.forEach((id) => {
    $(id).classList.toggle("waits", !r.ready);
    $(id).title = r.ready ? "" : `${r.message} A click now waits for the model and runs once it is ready.`;
  });
  if (r.phase !== (was && was.phase)) {
    refreshModel();
    if (state.wsState) refreshPath().catch(() => {});
  }
}

// Follow the model host's readiness until it is ready again (at start-up, after a restart or an outage, during a
// switch of model); one follower at a time.
let following = null;
export function watchReadiness() {
  if (following) return;
  following = followReadiness(showReadiness).then((r) => {
    following = null;
    showReadiness(r);
  });
}

// Run a queued action: a refusal with 503 + Retry-After (the model starting, the queue full) is sent again by
// itself, saying so in the action's own line.
export function act(method, url, body, say) {
  const waiting = (detail) => (state.ready && !state.ready.ready ? state.ready.message : detail);
  return api(method, url, body, {
    onWait: (left, detail) => say(`waiting for the model (${waiting(detail)}) — retrying in ${left} s`),
  });
}

export async function refreshQueue() {
  try {
    const q = await api("GET", "/api/jobs");
    $("queue-badge").textContent = `queue ${q.depth}/${q.capacity}`;
  } catch (e) {
    /* the badge keeps its last figure */
  }
}
