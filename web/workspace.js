// The workspace as the server holds it: its world, start, drawn path and settings, shown in the page's fields;
// the path controls (map, start, undo, clear, speed) edit it.
import { api } from "./api.js";
import { refreshDatasetStart } from "./datasets.js";
import { FormError, readField } from "./forms.js";
import { drawMinimapOverlay, zoneInfo } from "./minimap.js";
import { $, selectValue, setField, state, toast } from "./page.js";
import { forgetPlan } from "./planning.js";
import { forgetNavigation } from "./navigation.js";
import { showMeterBox } from "./meter.js";
import { clearRollout, loadRollout } from "./rollout.js";

export async function refreshWorkspace() {
  const ws = await api("GET", `/api/workspaces/${state.ws}`);
  state.wsState = ws;
  const planShown = state.plan && [ws.rank_id, ws.plan_id].includes(state.plan.id);
  if (state.plan && ws.last_event >= state.planSeq && !planShown) forgetPlan();
  showFields(ws);
  await refreshDatasetStart(ws);
  await refreshMap(ws);
  await refreshPath();
  if (ws.rollout_id && (!state.rollout || state.rollout.id !== ws.rollout_id))
    await loadRollout(ws.rollout_id, ws.frame);
}

function showFields(ws) {
  $("family").value = ws.world.family;
  setField("map-seed", ws.world.seed);
  $("sampler").value = ws.settings.sampler;
  setField("steps", ws.settings.steps);
  $("spacing").value = ws.settings.timestep_spacing ?? "";
  selectValue("time-skip", ws.settings.time_skip);
  selectValue("block", ws.settings.block ?? 1);
  setField("samples", ws.settings.samples);
  showMeterBox();
  setField("seed", ws.settings.seed === null ? "" : ws.settings.seed);
  if ($("preset").length > 1) $("preset").value = ws.preset ?? ""; // once the presets are listed
  $("speed").value = ws.speed;
  $("speed-v").textContent = Number(ws.speed).toFixed(1);
}

// The map under the minimap: the world's, or for a dataset start with no map, the recorded poses' extent.
async function refreshMap(ws) {
  if (state.dsMapless) {
    const P = state.dsTraj.poses,
      xs = P.map((p) => p[0]),
      ys = P.map((p) => p[1]);
    state.map = {
      mapless: true,
      bounds: [Math.min(...xs) - 2, Math.min(...ys) - 2, Math.max(...xs) + 2, Math.max(...ys) + 2],
    };
    $("minimap").removeAttribute("src");
  } else if (
    !state.map ||
    state.map.mapless ||
    state.map.family !== ws.world.family ||
    state.map.seed !== ws.world.seed
  ) {
    const another = state.map !== null;
    state.map = await api("GET", `/api/worlds/${ws.world.family}/${ws.world.seed}`);
    if (another) {
      forgetNavigation(); // the route, the path driven and the rollout's frames were of the map before
      clearRollout();
    }
    $("minimap").src = `/api/worlds/${ws.world.family}/${ws.world.seed}/minimap.png?size=256`;
  }
}

// The drawn path as the server resampled it, its cost (the server's estimate, from the model's measured speed)
// and the frames that cross a wall: asked again on every change of the path or the settings.
export async function refreshPath() {
  const ws = state.wsState,
    p = await api("GET", `/api/workspaces/${state.ws}/path`);
  state.path = p;
  $("path-info").textContent =
    `${ws.waypoints.length} waypoints → ${p.steps.length} frames → ${p.predictions} predictions`;
  $("wall-info").textContent = p.wall_warning ? "⚠ " + p.wall_warning : "";
  $("wall-info").hidden = !p.wall_warning;
  const hops = ws.settings.block > 1 ? ` in hops of ${ws.settings.block}` : "";
  $("cost").textContent = !(state.ready && state.ready.ready)
    ? "cost: estimated once the model is ready (it measures its speed at start-up)"
    : `cost ≈ ${p.cost_s.toFixed(1)} s (${p.predictions} predictions${hops} × ${ws.settings.steps} steps × ${ws.settings.samples} samples)`;
  drawMinimapOverlay();
  zoneInfo();
}

const edit = (method, path, body) =>
  api(method, `/api/workspaces/${state.ws}${path}`, body).catch((e) => toast(e.message, true));

$("undo").addEventListener("click", () => edit("DELETE", "/waypoints/last"));
$("clear").addEventListener("click", () => edit("DELETE", "/waypoints"));
$("random-start").addEventListener("click", () => edit("POST", "/random-start"));
$("speed").addEventListener("change", () => {
  $("speed-v").textContent = Number($("speed").value).toFixed(1);
  edit("PATCH", "", { speed: parseFloat($("speed").value) });
});
$("load-map").addEventListener("click", () => {
  let seed;
  try {
    seed = readField($("map-seed"));
  } catch (e) {
    if (!(e instanceof FormError)) throw e;
    toast(`Not sent: ${e.message}`, true);
    return;
  }
  edit("PATCH", "", { world: { family: $("family").value, seed } });
});
