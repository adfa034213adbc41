// The server behind the page. While it does not answer, the badges say so and the buttons wait; when it answers
// again the page shows what the server holds. A server that restarted (another instance id in GET /api/health)
// holds none of this tab's work: the page says so and offers to send back what it showed.
import { api } from "./api.js";
import { $, state } from "./page.js";
import { refreshQueue, showReadiness } from "./readiness.js";

const POLL_MS = 2000,
  TIMEOUT_MS = 4000; // a server that takes the connection but never answers is as gone as one that refuses it
const UNREACHABLE = {
  ready: false,
  phase: "unreachable",
  message: "The server does not answer: reconnecting…",
};

let instance = null,
  lost = false,
  checking = false;

// onRestart(): make the page anew from the restarted server; onBack(): refresh what a short outage may have missed.
export function watchServer({ onRestart, onBack }) {
  async function check() {
    if (checking) return;
    checking = true;
    try {
      const r = await fetch("/api/health", { signal: AbortSignal.timeout(TIMEOUT_MS) });
      if (!r.ok) throw new Error(`health: ${r.status}`);
      const h = await r.json();
      const restarted = instance !== null && h.instance !== instance;
      instance = h.instance;
      if (lost || restarted) {
        lost = false;
        $("queue-badge").classList.remove("err");
        await (restarted ? onRestart() : onBack());
      }
      await refreshQueue();
    } catch (e) {
      if (!lost) {
        lost = true;
        showReadiness(UNREACHABLE);
        $("queue-badge").textContent = "queue: –";
        $("queue-badge").classList.add("err");
      }
    } finally {
      checking = false;
    }
  }
  check(); // learns the instance this page started with
  setInterval(check, POLL_MS);
  return check; // call it to check now (the event stream lost its connection)
}

// What this tab had drawn before the restart, sent back on request: world, start, path, speed, goal, constraint
// and zones.
export function offerRestore(before, sendSettings) {
  const banner = $("server-banner");
  const held =
    before &&
    (before.waypoints.length || before.goal || before.forbidden.length || before.circles.length || before.preset);
  const when = new Date().toLocaleTimeString();
  $("server-banner-text").textContent = held
    ? `The server restarted (${when}): it no longer holds this tab's path, goal or zones.`
    : `The server restarted (${when}); the page is in step with it again.`;
  $("server-restore").hidden = !held;
  banner.hidden = false;
  $("server-restore").onclick = async () => {
    try {
      await restore(before);
      await sendSettings();
      banner.hidden = true;
    } catch (e) {
      $("server-banner-text").textContent = `Could not restore: ${e.message}`;
    }
  };
  $("server-dismiss").onclick = () => {
    banner.hidden = true;
  };
}

async function restore(ws) {
  const [x, y, yaw] = ws.goal || [];
  await api("PATCH", `/api/workspaces/${state.ws}`, {
    world: ws.world,
    start: ws.start,
    waypoints: ws.waypoints,
    speed: ws.speed,
    preset: ws.preset,
    ...(ws.goal ? { goal: { x, y, yaw } } : {}),
  });
  if (ws.forbidden.length || ws.circles.length)
    await api("PUT", `/api/planning/workspaces/${state.ws}/forbidden`, {
      zones: ws.forbidden.map(([xmin, ymin, xmax, ymax]) => ({ xmin, ymin, xmax, ymax })),
      circles: ws.circles.map(([cx, cy, radius]) => ({ x: cx, y: cy, radius })),
    });
}
