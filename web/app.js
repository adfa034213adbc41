// NWM Explorer page: 2D panels around the viser scene. No build step, nothing from the internet.
import { api, followReadiness } from "./api.js";
import * as charts from "./charts.js";
import { setUpDrive } from "./drive.js";
import { FormError, readField, readFields, setLimits, showServerErrors } from "./forms.js";
import { drawFan, forgetCandidates, pickCandidate, planBusy, planSummary, showRankingTable } from "./ranking.js";
import { comparisonLine, drawOther, otherWorldModel } from "./compare.js";

const $ = (id) => document.getElementById(id);
// Show a value set through the API even when the menu does not list it (else it would read back as "").
function selectValue(id, value) {
  const el = $(id), v = String(value);
  if (![...el.options].some((o) => o.value === v)) el.add(new Option(v, v));
  el.value = v;
}
const state = { ws: null, wsState: null, rollout: null, frame: 0, map: null, jobId: null, plan: null, selected: null, es: null, ready: null, pushed: null };

function toast(msg, isErr) { const el = $("rollout-info"); el.textContent = msg; el.className = isErr ? "err" : "muted"; }

// ------------------------------------------------------------------------------------- start-up
async function boot() {
  const auth = await api("GET", "/api/auth");
  if (auth.token_required && !auth.authorised) { $("login").hidden = false; return; }
  $("app").hidden = false;
  followReadiness(showReadiness).then(showReadiness);
  let wid = sessionStorage.getItem("nwm-ws");
  if (!wid) { wid = (await api("POST", "/api/workspaces")).id; sessionStorage.setItem("nwm-ws", wid); }
  state.ws = wid;
  await loadOptions();
  $("ws-badge").textContent = "workspace " + wid;
  const proto = location.protocol === "https:" ? "wss:" : "ws:";
  $("scene").src = `/viser/?websocket=${proto}//${location.host}/viser/ws/${wid}`;
  await refreshModel();
  loadModels();
  await refreshWorkspace();
  await loadPresets();
  loadDatasets();
  followEvents();
  refreshSessions();
  setInterval(refreshQueue, 2000);
  const params = new URLSearchParams(location.search);
  if (params.get("session")) {
    try {
      state.pendingFrame = parseInt(params.get("frame") || "0", 10);
      await api("POST", `/api/sessions/${encodeURIComponent(params.get("session"))}/replay?workspace=${wid}`);
      toast(`Opening session ${params.get("session")}…`);
    } catch (e) { toast(e.message, true); }
  }
}
$("login-form").addEventListener("submit", async (ev) => {
  ev.preventDefault();
  try { await api("POST", "/api/auth", { token: $("token").value }); location.reload(); }
  catch (e) { $("login-msg").textContent = e.message; }
});

// The menus of settings list what the API accepts (GET /api/options), not a copy kept here.
async function loadOptions() {
  const opts = await api("GET", "/api/options");
  setLimits(opts.limits);
  state.limits = opts.limits;
  document.querySelectorAll("select[data-options]").forEach((sel) => {
    sel.innerHTML = "";
    if (sel.hasAttribute("data-model-default")) sel.add(new Option("model default", ""));
    opts[sel.dataset.options].forEach((name) => sel.add(new Option(name, name)));
    sel.value = sel.dataset.initial ?? (sel.dataset.options === "samplers" ? opts.defaults.sampler : sel.options[0].value);
  });
}
// The knobs' "model default" names the hosted model's own spacing, which a request without one gets (the A/B
// arms may name other models, so theirs stays unnamed).
function labelModelDefault(card) {
  const first = $("spacing").options[0];
  if (first) first.textContent = card.default_timestep_spacing ? `model default (${card.default_timestep_spacing})` : "model default";
}
async function loadModels() {
  try { const m = await api("GET", "/api/models"); const sel = $("model-select"); sel.innerHTML = "";
    m.models.forEach((x) => { const o = document.createElement("option"); o.value = x.name; o.textContent = x.name + (x.default ? " (default)" : "");
      o.selected = x.name === m.current; sel.appendChild(o); });
    ["ab-a-model", "ab-b-model"].forEach((id) => { const s = $(id), keep = s.value; s.innerHTML = "";
      m.models.forEach((x) => { const o = document.createElement("option"); o.value = x.name; o.textContent = x.name; s.appendChild(o); });
      s.value = keep && m.models.some((x) => x.name === keep) ? keep : m.current; });
  } catch (e) { /* ignore */ }
}
$("model-select").addEventListener("change", async () => {
  $("model-badge").textContent = "model: loading…";
  try { await api("POST", "/api/models/select", { name: $("model-select").value }); } catch (e) { toast(e.message, true); }
  await refreshModel();
});
async function refreshModel() {   // the card appears once the weights are loaded (the readiness says when)
  try { const card = await api("GET", "/api/models/current");
    $("model-badge").textContent = `model: ${card.name}` + (card.trained ? "" : " (untrained)");
    $("warning").hidden = !card.warning; $("warning").textContent = card.warning || "";
    state.card = card; charts.renderCard($("model-card"), card); labelModelDefault(card);
  } catch (e) { /* still loading: showReadiness fetches it again */ }
}

// ------------------------------------------------------------------------------------- readiness
// Live drive answers key presses at once, so it waits for the model; the queued actions may be clicked early:
// their request waits for the model by itself (see act()).
const LIVE_BUTTONS = () => [...document.querySelectorAll(".drive-keys button")];
const QUEUED_BUTTONS = ["rollout", "ab-run", "rank", "plan", "ds-replay"];
function showReadiness(r) {
  const was = state.ready; state.ready = r;
  const badge = $("ready-badge");
  badge.textContent = r.ready ? "ready" : r.message; badge.className = "badge " + (r.ready ? "ok" : r.phase === "failed" || r.phase === "stopped" ? "err" : "busy");
  badge.title = r.message;
  LIVE_BUTTONS().forEach((b) => { b.disabled = !r.ready; b.title = r.ready ? "" : `Not yet: ${r.message}`; });
  QUEUED_BUTTONS.forEach((id) => { $(id).classList.toggle("waits", !r.ready);
    $(id).title = r.ready ? "" : `${r.message} A click now waits for the model and runs once it is ready.`; });
  if (r.phase !== (was && was.phase)) { refreshModel(); if (state.wsState) refreshPath().catch(() => {}); }
}
// Run a queued action: a refusal with 503 + Retry-After (the model starting, the queue full) is sent again by
// itself, saying so in the action's own line.
function act(method, url, body, say) {
  return api(method, url, body, { onWait: (left, detail) =>
    say(`waiting for the model (${state.ready && !state.ready.ready ? state.ready.message : detail}) — retrying in ${left} s`) });
}
async function refreshQueue() {
  try { const q = await api("GET", "/api/jobs"); $("queue-badge").textContent = `queue ${q.depth}/${q.capacity}`; } catch (e) { /* ignore */ }
}

// ------------------------------------------------------------------------------------- workspace state
// A field being typed in, or holding a refused value with its message, keeps what the user wrote.
function setField(id, value) { const el = $(id); if (el !== document.activeElement && !el.classList.contains("invalid")) el.value = value; }
async function refreshWorkspace() {
  const ws = await api("GET", `/api/workspaces/${state.ws}`);
  state.wsState = ws;
  if (state.plan && ws.last_event >= state.planSeq && ![ws.rank_id, ws.plan_id].includes(state.plan.id)) forgetPlan();
  $("family").value = ws.world.family; setField("map-seed", ws.world.seed);
  $("sampler").value = ws.settings.sampler; setField("steps", ws.settings.steps);
  $("spacing").value = ws.settings.timestep_spacing ?? "";
  selectValue("time-skip", ws.settings.time_skip); selectValue("block", ws.settings.block ?? 1);
  setField("samples", ws.settings.samples);
  setField("seed", ws.settings.seed === null ? "" : ws.settings.seed);
  $("speed").value = ws.speed; $("speed-v").textContent = Number(ws.speed).toFixed(1);
  await refreshDatasetStart(ws);
  if (state.dsMapless) {
    const P = state.dsTraj.poses, xs = P.map((p) => p[0]), ys = P.map((p) => p[1]);
    state.map = { mapless: true, bounds: [Math.min(...xs) - 2, Math.min(...ys) - 2, Math.max(...xs) + 2, Math.max(...ys) + 2] };
    $("minimap").removeAttribute("src");
  } else if (!state.map || state.map.mapless || state.map.family !== ws.world.family || state.map.seed !== ws.world.seed) {
    state.map = await api("GET", `/api/worlds/${ws.world.family}/${ws.world.seed}`);
    $("minimap").src = `/api/worlds/${ws.world.family}/${ws.world.seed}/minimap.png?size=256`;
  }
  await refreshPath();
  if (ws.rollout_id && (!state.rollout || state.rollout.id !== ws.rollout_id)) await loadRollout(ws.rollout_id, ws.frame);
}
// The drawn path as the server resampled it, its cost (the server's estimate, from the model's measured speed)
// and the frames that cross a wall: asked again on every change of the path or the settings.
async function refreshPath() {
  const ws = state.wsState, p = await api("GET", `/api/workspaces/${state.ws}/path`);
  state.path = p;
  $("path-info").textContent = `${ws.waypoints.length} waypoints → ${p.steps.length} frames → ${p.predictions} predictions`;
  $("wall-info").textContent = p.wall_warning ? "⚠ " + p.wall_warning : ""; $("wall-info").hidden = !p.wall_warning;
  $("cost").textContent = !(state.ready && state.ready.ready) ? "cost: estimated once the model is ready (it measures its speed at start-up)"
    : `cost ≈ ${p.cost_s.toFixed(1)} s (${p.predictions} predictions${ws.settings.block > 1 ? ` in hops of ${ws.settings.block}` : ""} × ${ws.settings.steps} steps × ${ws.settings.samples} samples)`;
  drawMinimapOverlay(); zoneInfo();
}
// The 256-pixel minimap shows the map's bounds in a margin of 8 pixels: world <-> minimap pixels.
function mapScale() { const [xmin, ymin, xmax, ymax] = state.map.bounds; return { xmin, ymin, s: 240 / Math.max(xmax - xmin, ymax - ymin) }; }
function mapPx(x, y) { const { xmin, ymin, s } = mapScale(); return [8 + (x - xmin) * s, 248 - (y - ymin) * s, s]; }
function pxMap(px, py) { const { xmin, ymin, s } = mapScale(); return [xmin + (px - 8) / s, ymin + (248 - py) / s]; }
function drawMinimapOverlay() {
  const c = $("minimap-overlay"), g = c.getContext("2d"); c.width = 256; c.height = 256;
  g.clearRect(0, 0, 256, 256);
  const ws = state.wsState; if (!ws || !state.map) return;
  if (ws.dataset && state.dsTraj) { g.fillStyle = "rgba(110,110,140,.8)";
    state.dsTraj.poses.forEach(([x, y], i) => { const [px, py] = mapPx(x, y); g.fillRect(px - 1, py - 1, 2, 2);
      if (i === ws.dataset.t) { g.strokeStyle = "#7c3aed"; g.lineWidth = 2; g.strokeRect(px - 4, py - 4, 8, 8); } }); }
  (ws.forbidden || []).forEach(([x0, y0, x1, y1]) => { const [a, b] = mapPx(x0, y1), [c2, d] = mapPx(x1, y0);
    g.fillStyle = "rgba(230,30,30,.4)"; g.fillRect(a, b, c2 - a, d - b); });
  (ws.circles || []).forEach(([cx, cy, r]) => { const [px, py, s] = mapPx(cx, cy);
    g.fillStyle = "rgba(230,30,30,.4)"; g.beginPath(); g.arc(px, py, r * s, 0, 7); g.fill(); });
  if (state.drag && state.drag.preview) state.drag.preview(g);
  const pts = [[ws.start.x, ws.start.y], ...ws.waypoints];
  g.strokeStyle = "#f0c828"; g.lineWidth = 2; g.beginPath();
  pts.forEach(([x, y], i) => { const [px, py] = mapPx(x, y); i ? g.lineTo(px, py) : g.moveTo(px, py); }); g.stroke();
  if (state.path) { const bad = new Set(state.path.violations || []), walls = new Set(state.path.walls || []);
    state.path.poses.forEach(([x, y], i) => { const [px, py] = mapPx(x, y);
      if (bad.has(i)) { g.fillStyle = "#ff0000"; g.fillRect(px - 3, py - 3, 6, 6); }
      else if (walls.has(i)) { g.fillStyle = "#ff8c00"; g.fillRect(px - 3, py - 3, 6, 6); }
      else { g.fillStyle = "#111"; g.fillRect(px - 1, py - 1, 2, 2); } }); }
  const [sx, sy] = mapPx(ws.start.x, ws.start.y);
  g.fillStyle = "#000"; g.beginPath(); g.arc(sx, sy, 4, 0, 7); g.fill();
  g.strokeStyle = "#000"; g.beginPath(); g.moveTo(sx, sy); g.lineTo(sx + 12 * Math.cos(ws.start.yaw), sy - 12 * Math.sin(ws.start.yaw)); g.stroke();
  if (ws.goal) { const [gx, gy] = mapPx(ws.goal[0], ws.goal[1]); g.fillStyle = "#c81ec8"; g.fillRect(gx - 4, gy - 4, 8, 8); }
  if (state.plan && state.plan.candidates) drawFan(g, state.plan, state.selected, mapPx);
  if (state.other) drawOther(g, state.other, mapPx);   // on top: it may share a line with the fan
}
// minimap tools: click (waypoint / start / goal) or drag (forbidden rectangle / circle)
function evMap(ev) { const r = $("minimap-overlay").getBoundingClientRect();
  const px = (ev.clientX - r.left) * 256 / r.width, py = (ev.clientY - r.top) * 256 / r.height;
  return { px, py, xy: pxMap(px, py) }; }
async function putZones(zones, circles) {
  await api("PUT", `/api/planning/workspaces/${state.ws}/forbidden`, {
    zones: zones.map(([xmin, ymin, xmax, ymax]) => ({ xmin, ymin, xmax, ymax })),
    circles: circles.map(([x, y, radius]) => ({ x, y, radius })) });
}
$("minimap-overlay").addEventListener("mousedown", (ev) => {
  if (!state.map) return; ev.preventDefault();
  const p0 = evMap(ev), tool = $("map-tool").value; state.drag = { tool, p0, p1: p0 };
  if (tool === "rect") state.drag.preview = (g) => { const a = state.drag.p0, b = state.drag.p1; g.strokeStyle = "#dc2626"; g.lineWidth = 2;
    g.setLineDash([4, 3]); g.strokeRect(Math.min(a.px, b.px), Math.min(a.py, b.py), Math.abs(b.px - a.px), Math.abs(b.py - a.py)); g.setLineDash([]); };
  if (tool === "circle") state.drag.preview = (g) => { const a = state.drag.p0, b = state.drag.p1; g.strokeStyle = "#dc2626"; g.lineWidth = 2;
    g.setLineDash([4, 3]); g.beginPath(); g.arc(a.px, a.py, Math.hypot(b.px - a.px, b.py - a.py), 0, 7); g.stroke(); g.setLineDash([]); };
});
$("minimap-overlay").addEventListener("mousemove", (ev) => { if (state.drag) { state.drag.p1 = evMap(ev); if (state.drag.preview) drawMinimapOverlay(); } });
window.addEventListener("mouseup", async (ev) => {
  const d = state.drag; if (!d) return; state.drag = null;
  const p1 = d.tool === "rect" || d.tool === "circle" ? d.p1 : evMap(ev), ws = state.wsState;
  const [x0, y0] = d.p0.xy, [x1, y1] = p1.xy;
  try {
    if (d.tool === "waypoint") await api("POST", `/api/workspaces/${state.ws}/waypoints`, { x: x0, y: y0 });
    else if (d.tool === "start") await api("PATCH", `/api/workspaces/${state.ws}`, { start: { x: x0, y: y0, yaw: ws.start.yaw } });
    else if (d.tool === "goal") { const last = ws.waypoints.length ? ws.waypoints[ws.waypoints.length - 1] : [ws.start.x, ws.start.y];
      await api("PATCH", `/api/workspaces/${state.ws}`, { goal: { x: x0, y: y0, yaw: Math.atan2(y0 - last[1], x0 - last[0]) } }); }
    else if (d.tool === "rect") { const r = [Math.min(x0, x1), Math.min(y0, y1), Math.max(x0, x1), Math.max(y0, y1)];
      if (r[2] - r[0] < 0.05 || r[3] - r[1] < 0.05) { $("zone-info").textContent = "drag from one corner to the opposite one"; drawMinimapOverlay(); return; }
      await putZones([...(ws.forbidden || []), r], ws.circles || []); }
    else if (d.tool === "circle") { const r = Math.hypot(x1 - x0, y1 - y0);
      if (r < 0.05) { $("zone-info").textContent = "press at the centre and drag out the radius"; drawMinimapOverlay(); return; }
      await putZones(ws.forbidden || [], [...(ws.circles || []), [x0, y0, r]]); }
  } catch (e) { toast(e.message, true); $("zone-info").textContent = e.message; }
  drawMinimapOverlay();
});
$("zones-clear").addEventListener("click", () => putZones([], []).catch((e) => toast(e.message, true)));
function zoneInfo() {
  const ws = state.wsState; if (!ws) return;
  const nz = (ws.forbidden || []).length + (ws.circles || []).length, bad = (state.path && state.path.violations) || [];
  let t = nz ? `${nz} forbidden zone${nz > 1 ? "s" : ""}` : "no forbidden zones";
  if (nz && state.path && state.path.poses.length) t += bad.length ? ` · ⚠ the drawn path enters a zone at ${bad.length} frame(s) (red)` : " · the drawn path avoids them";
  if (state.plan && state.plan.candidates) { const v = state.plan.candidates.filter((k) => !k.feasible).length;
    t += ` · ${v}/${state.plan.candidates.length} candidates violate a constraint (grey, dashed)`; }
  $("zone-info").textContent = t; $("zone-info").className = bad.length ? "warn" : "muted";
}

// ------------------------------------------------------------------------------------- events (SSE)
function followEvents() {
  const es = new EventSource(`/api/workspaces/${state.ws}/events`);
  state.es = es;
  let refreshTimer = null;
  const soon = () => { clearTimeout(refreshTimer); refreshTimer = setTimeout(() => refreshWorkspace().catch(() => {}), 80); };
  ["world", "start", "waypoints", "settings", "goal", "forbidden", "source"].forEach((t) => es.addEventListener(t, soon));
  es.addEventListener("settings", () => { state.pushed = null; });  // changed elsewhere: send the page's again
  es.addEventListener("model", () => { refreshModel(); loadModels(); });
  es.addEventListener("ab_done", (e) => loadAB(JSON.parse(e.data).ab_id));
  es.addEventListener("ab_failed", (e) => { const d = JSON.parse(e.data); $("ab-info").textContent = `A/B ${d.status}: ${d.error}`; });
  es.addEventListener("rollout_started", (e) => { const d = JSON.parse(e.data); state.expected = d.n; $("progress").value = 0; $("cancel").disabled = false; toast(`rolling out ${d.n} predictions, seed ${d.seed}…`); });
  es.addEventListener("rollout_frame", (e) => { const d = JSON.parse(e.data); $("progress").value = (d.step + 1) / (state.expected || 1); });
  es.addEventListener("rollout_done", async (e) => { const d = JSON.parse(e.data); $("progress").value = 1; $("cancel").disabled = true;
    const f = state.pendingFrame || 0; state.pendingFrame = 0; await loadRollout(d.rollout_id, f);
    const tell = (what, body) => api("POST", `/api/workspaces/${state.ws}/${what}`, body).catch(() => {}); if (f) tell("frame", { frame: f });
    requestAnimationFrame(() => setTimeout(() => tell("shown", { rollout_id: d.rollout_id }))); });  // painted: the 3D scene draws it now
  es.addEventListener("rollout_failed", (e) => { const d = JSON.parse(e.data); $("cancel").disabled = true; toast(`rollout ${d.status}: ${d.error}`, true); });
  es.addEventListener("frame", (e) => selectFrame(JSON.parse(e.data).frame, false));
  es.addEventListener("session_saved", () => refreshSessions());
  ["plan_started", "rank_done", "plan_done", "plan_progress", "plan_failed"].forEach((t) => es.addEventListener(t, (e) => onPlanEvent(t, JSON.parse(e.data))));
}

// ------------------------------------------------------------------------------------- rollouts
// The knobs as the API takes them; a FormError (named beside each wrong field) when one is out of its limits.
function knobSettings() {
  const v = readFields({ steps: $("steps"), samples: $("samples"), seed: [$("seed"), { optional: true }] });
  return { sampler: $("sampler").value, steps: v.steps, timestep_spacing: $("spacing").value || null,
           time_skip: parseInt($("time-skip").value, 10), block: parseInt($("block").value, 10), samples: v.samples, seed: v.seed };
}
// Send the knobs unless the server has them from this page already (then show their cost); false, saying why, if wrong.
async function pushSettings(say = toast) {
  let settings;
  try { settings = knobSettings(); } catch (e) { if (!(e instanceof FormError)) throw e; say(`Not sent: ${e.message}`, true); return false; }
  const sent = JSON.stringify(settings); if (sent === state.pushed) return true;
  try { state.wsState = await api("PATCH", `/api/workspaces/${state.ws}`, { settings }); state.pushed = sent; await refreshPath(); return true; }
  catch (e) { showServerErrors(e); say(e.message, true); return false; }
}
["sampler", "steps", "spacing", "time-skip", "block", "samples", "seed"].forEach((id) => $(id).addEventListener("change", () => pushSettings()));
$("speed").addEventListener("change", async () => { $("speed-v").textContent = Number($("speed").value).toFixed(1);
  await api("PATCH", `/api/workspaces/${state.ws}`, { speed: parseFloat($("speed").value) }).catch((e) => toast(e.message, true)); });
$("rollout").addEventListener("click", async () => {
  try { if (!(await pushSettings())) return;
    const j = await act("POST", `/api/workspaces/${state.ws}/rollout`, undefined, toast);
    state.jobId = j.id; $("job-info").textContent = j.status === "done" ? (j.cached ? "cached" : "done") : `position ${j.position}, ETA ${j.eta_s.toFixed(1)} s`;
  } catch (e) { toast(e.message, true); }
});
$("cancel").addEventListener("click", async () => { if (state.jobId) await api("DELETE", `/api/jobs/${state.jobId}`).catch(() => {}); });
$("undo").addEventListener("click", () => api("DELETE", `/api/workspaces/${state.ws}/waypoints/last`).catch((e) => toast(e.message, true)));
$("clear").addEventListener("click", () => api("DELETE", `/api/workspaces/${state.ws}/waypoints`).catch((e) => toast(e.message, true)));
$("load-map").addEventListener("click", () => api("PATCH", `/api/workspaces/${state.ws}`,
  { world: { family: $("family").value, seed: readField($("map-seed")) } }).catch((e) => toast(e instanceof FormError ? `Not sent: ${e.message}` : e.message, true)));
$("random-start").addEventListener("click", () => api("POST", `/api/workspaces/${state.ws}/random-start`).catch((e) => toast(e.message, true)));

async function loadRollout(id, frame) {
  const r = await api("GET", `/api/rollouts/${id}?inline=true`);  // every frame in this one response
  state.rollout = r;
  const mk = (urls, row) => { const el = $(row); el.innerHTML = "";
    (urls || []).forEach((u, i) => { const img = new Image(); img.src = u; img.dataset.i = i; img.title = `step ${i + 1}`;
      img.addEventListener("click", () => api("POST", `/api/workspaces/${state.ws}/frame`, { frame: i }).catch(() => {}));
      el.appendChild(img); }); };
  $("truth-label").textContent = truthLabel(r.truth);
  mk(r.images.pred, "strip-pred"); mk(r.images.truth, "strip-truth"); mk(r.images.diff, "strip-diff"); mk(r.images.context, "strip-context");
  mk(r.images.spread, "strip-spread"); $("spread-row").hidden = !r.images.spread;
  const far = r.truth && r.truth.kind === "nearest_recorded" ? r.truth.distance || [] : [];
  far.forEach((d, i) => { const img = $("strip-truth").children[i]; if (img) img.title = `step ${i + 1}: the nearest recorded frame, ${d.toFixed(2)} m (pose distance) away`; });
  $("strip-info").textContent = `${r.id} · seed ${r.seed} · ${r.settings.sampler}${r.settings.steps} ${r.settings.timestep_spacing} · skip ${r.time_skip}${r.settings.block > 1 ? ` · ${r.settings.block} per hop` : ""}`;
  if (far.length) $("strip-info").textContent += ` · truth up to ${Math.max(...far).toFixed(2)} m from the imagined pose (median ${[...far].sort((a, b) => a - b)[far.length >> 1].toFixed(2)} m): the further, the less it says`;
  $("timeline").max = Math.max(r.n_predictions - 1, 0); $("timeline").disabled = false;
  const t = r.timing;
  toast(`${r.n_predictions} predictions, seed ${r.seed}: ${Math.round(t.request_to_last_frame_ms || t.compute_ms)} ms server-side` + (r.warning ? ` — ${r.warning}` : ""), false);
  if (r.warning && !r.images.truth) { $("upload-info").hidden = false; $("upload-info").textContent = r.warning; }
  const tb = $("actions").querySelector("tbody"); tb.innerHTML = "";
  r.actions.forEach((a, i) => { const tr = document.createElement("tr"); tr.dataset.i = i;
    const ps = r.metrics.psnr[i], ss = r.metrics.ssim[i];
    tr.innerHTML = `<td>${i + 1}</td><td>${a.metric[0].toFixed(2)}</td><td>${a.metric[1].toFixed(2)}</td><td>${a.dyaw_deg.toFixed(0)}</td>` +
      `<td>(${a.action.map((v) => v.toFixed(2)).join(", ")})</td><td>${ps === undefined ? "–" : ps.toFixed(1)}</td><td>${ss === undefined ? "–" : ss.toFixed(2)}</td>`;
    tb.appendChild(tr); });
  charts.drawErrorCurve($("error-curve"), state.rollout, state.frame);
  selectFrame(frame || 0, false);
}
function selectFrame(i, push) {
  const r = state.rollout; if (!r) return;
  i = Math.max(0, Math.min(i, r.n_predictions - 1)); state.frame = i;
  $("timeline").value = i; $("frame-label").textContent = `${i + 1}/${r.n_predictions}`;
  document.querySelectorAll(".strip img").forEach((img) => img.classList.toggle("sel", +img.dataset.i === i && img.parentElement.id !== "strip-context"));
  document.querySelectorAll(".strip img.sel").forEach(centreInStrip);
  document.querySelectorAll("#actions tbody tr").forEach((tr) => tr.classList.toggle("sel", +tr.dataset.i === i));
  $("big-pred").src = r.images.pred[i];
  $("big-truth").src = r.images.truth ? r.images.truth[i] : ""; $("big-diff").src = r.images.diff ? r.images.diff[i] : "";
  charts.drawErrorCurve($("error-curve"), state.rollout, state.frame);
  if (push) api("POST", `/api/workspaces/${state.ws}/frame`, { frame: i }).catch(() => {});
}
$("timeline").addEventListener("input", () => selectFrame(parseInt($("timeline").value, 10), true));
function centreInStrip(img) {   // the strip follows the timeline: its selected frame scrolled to the middle
  const strip = img.parentElement, a = img.getBoundingClientRect(), b = strip.getBoundingClientRect();
  strip.scrollLeft += a.left + a.width / 2 - (b.left + strip.clientWidth / 2);
}


// ------------------------------------------------------------------------------------- live drive
setUpDrive(() => state.ws, knobSettings, () => state.ready);

// ------------------------------------------------------------------------------------- upload
$("upload").addEventListener("change", async () => {
  const f = $("upload").files[0]; if (!f) return;
  try { const r = await api("POST", "/api/uploads", f, { raw: true });
    await api("PATCH", `/api/workspaces/${state.ws}`, { upload_id: r.upload_id, use_upload: true });
    $("use-upload").disabled = false; $("use-upload").checked = true;
    $("upload-info").hidden = false; $("upload-info").textContent = "⚠ " + r.warning;
  } catch (e) { $("upload-info").hidden = false; $("upload-info").textContent = e.message; }
});
$("use-upload").addEventListener("change", () => api("PATCH", `/api/workspaces/${state.ws}`, { use_upload: $("use-upload").checked }).catch(() => {}));

// ------------------------------------------------------------------------------------- planning
async function loadPresets() {
  try { const p = await api("GET", "/api/planning/presets");
    const sel = $("preset"); p.presets.forEach((x) => { const o = document.createElement("option"); o.value = x.name; o.textContent = x.label || x.name; sel.appendChild(o); });
  } catch (e) { $("plan-info").textContent = e.message; $("rank").disabled = $("plan").disabled = true; }
}
$("goal-from-path").addEventListener("click", async () => {
  const p = state.path, say = (m) => { $("plan-info").textContent = m; };
  if (!p || !p.poses.length) { say("draw a path first: its end becomes the goal"); return; }
  const g = p.poses[p.poses.length - 1];
  await api("PATCH", `/api/workspaces/${state.ws}`, { goal: { x: g[0], y: g[1], yaw: g[2] } })
    .then(() => say(`goal set at the path's end (${g[0].toFixed(2)}, ${g[1].toFixed(2)}): rank or plan toward it`), (e) => say(e.message));
});
async function planRun(kind) {
  const say = (m) => { $("plan-info").textContent = m; }, t0 = performance.now();   // the click: what the person waits
  try { const n = readField($("rank-n"));
    if (!(await pushSettings(say))) return;
    const j = await act("POST", `/api/planning/workspaces/${state.ws}/${kind}`, { n, preset: $("preset").value || null, world_model: $("world-model").value }, say);
    if (["queued", "running"].includes(j.status)) { state.planJob = { id: j.id, t0 }; planBusy(true); } say(`${kind}: position ${j.position}, ETA ${(j.eta_s || 0).toFixed(1)} s…`);
  } catch (e) { say(e instanceof FormError ? `Not sent: ${e.message}` : e.message); }
}
["rank", "plan"].forEach((kind) => $(kind).addEventListener("click", () => planRun(kind)));
$("plan-cancel").addEventListener("click", () => { if (state.planJob) api("DELETE", `/api/jobs/${state.planJob.id}`).catch(() => {}); });
async function onPlanEvent(type, d) {   // every client's jobs on this workspace (the scene's too) keep the buttons honest
  if (type === "plan_started") { planBusy(true); return; }
  if (type === "plan_progress") { $("plan-info").textContent = `CEM iteration ${d.iteration + 1}: best energy ${Number(d.best).toFixed(3)}`; return; }
  const took = state.planJob ? (performance.now() - state.planJob.t0) / 1000 : null; state.planJob = null; planBusy(false);
  if (type === "plan_failed") { $("plan-info").textContent = `planning ${d.status}: ${d.error || "no result"}`; return; }
  const r = await api("GET", `/api/planning/results/${d.plan_id}`); state.other = otherWorldModel(r, state.plan, state.other);
  state.plan = r; state.selected = null; state.planSeq = d.seq; $("plan-info").textContent = planSummary(r, took) + comparisonLine(state.other);
  charts.drawEnergyBars($("energy-bars"), state.plan); drawMinimapOverlay(); zoneInfo(); forgetCandidates();
  showRankingTable($("ranking-table"), r, (i) => selectCandidate(i));
}
function selectCandidate(i) { state.selected = i; drawMinimapOverlay(); pickCandidate(state.ws, state.plan, i, (m) => { $("plan-info").textContent = m; }); }
function forgetPlan() {   // the workspace left it behind (a new map, a dataset start): so do its views here
  state.plan = state.selected = state.other = null; $("plan-info").textContent = ""; forgetCandidates(); zoneInfo();
  const bars = $("energy-bars"); bars.getContext("2d").clearRect(0, 0, bars.width, bars.height);
}
$("energy-bars").addEventListener("click", async (ev) => {   // click a bar: roll that candidate out
  const r = state.plan; if (!r) return;
  const c = ev.target, rect = c.getBoundingClientRect(), x = (ev.clientX - rect.left) * c.width / rect.width;
  const es = r.candidates.map((k) => k.energy), n = es.length, bw = (c.width - 20) / n;
  const order = es.map((e, i) => i).sort((a, b) => (es[a] ?? 1e30) - (es[b] ?? 1e30));
  const rank = Math.floor((x - 10) / bw); if (rank < 0 || rank >= n) return;
  try { await api("POST", `/api/planning/workspaces/${state.ws}/candidates/${order[rank]}/rollout?plan_id=${r.id}`);
    selectCandidate(order[rank]);
    $("plan-info").textContent = `rolling out candidate #${order[rank]} (rank ${rank + 1}, energy ${es[order[rank]] === null ? "inf" : es[order[rank]].toFixed(3)}); ` +
      "your drawn path stays as it is (the button below makes the candidate the path)";
  } catch (e) { $("plan-info").textContent = e.message; }
});

// ------------------------------------------------------------------------------------- export + sessions
async function exportAs(fmt) {
  if (!state.rollout) { $("export-info").textContent = "roll out a path first"; return; }
  try { const r = await api("POST", "/api/export", { rollout_id: state.rollout.id, format: fmt });
    $("export-info").innerHTML = `<a href="${r.url}" download>${r.name}</a> (${(r.bytes / 1024).toFixed(0)} KiB)`;
    if (fmt === "mp4") { $("export-video").src = r.url; $("export-video").hidden = false; }
    else { $("export-gif-img").src = r.url; $("export-gif-img").hidden = false; }
  } catch (e) { $("export-info").textContent = e.message; }
}
$("export-gif").addEventListener("click", () => exportAs("gif"));
$("export-mp4").addEventListener("click", () => exportAs("mp4"));
$("save-session").addEventListener("click", async () => {
  if (!state.rollout) { $("export-info").textContent = "roll out a path first"; return; }
  try { const r = await api("POST", `/api/sessions?workspace=${state.ws}`, { rollout_id: state.rollout.id, name: `session ${new Date().toLocaleString()}`, frame: state.frame });
    $("export-info").innerHTML = `saved <a href="${r.url}">${r.id}</a> — opens at frame ${state.frame + 1}`; refreshSessions();
  } catch (e) { $("export-info").textContent = e.message; }
});
async function refreshSessions() {
  try { const r = await api("GET", "/api/sessions"); const ul = $("sessions"); ul.innerHTML = "";
    r.sessions.slice(0, 20).forEach((s) => { const li = document.createElement("li");
      li.innerHTML = `<a href="/?session=${s.id}&frame=${s.frame}">${s.id}</a> ${s.name.replace(/[<>&]/g, "")} · ${s.steps} steps · seed ${s.seed}`; ul.appendChild(li); });
  } catch (e) { /* ignore */ }
}

// ------------------------------------------------------------------------------------- datasets
function truthLabel(t) { const k = t && t.kind; return k === "recorded" ? "recorded frames" : k === "nearest_recorded" ? "nearest recorded" : k === "none" ? "no truth" : "truth (oracle)"; }
async function loadDatasets() {
  try { const d = await api("GET", "/api/datasets"); const sel = $("ds-name"); sel.innerHTML = ""; state.datasets = {};
    d.datasets.forEach((x) => { state.datasets[x.name] = x; const o = document.createElement("option"); o.value = x.name;
      o.textContent = x.name + (x.error ? " (unusable)" : x.has_maps ? " (with maps)" : " (no maps)"); sel.appendChild(o); });
    if (!d.datasets.length) { $("ds-info").textContent = "No datasets configured: start the server with --dataset NAME=DIR (or datasets: in its config)";
      ["ds-start", "ds-replay", "ds-clear"].forEach((id) => { $(id).disabled = true; }); return; }
    await loadTrajs();
  } catch (e) { $("ds-info").textContent = e.message; }
}
async function loadTrajs() {
  const name = $("ds-name").value; if (!name) return;
  try { const r = await api("GET", `/api/datasets/${encodeURIComponent(name)}/trajectories?limit=500`); const sel = $("ds-traj"); sel.innerHTML = "";
    r.trajectories.forEach((t) => { const o = document.createElement("option"); o.value = t.name; o.textContent = `${t.name} (${t.split}, ${t.length} frames)`; sel.appendChild(o); });
    previewFrame();
  } catch (e) { $("ds-info").textContent = e.message; }
}
function previewFrame() {
  const n = $("ds-name").value, t = $("ds-traj").value; let i;
  try { i = readField($("ds-t")); } catch (e) { return; }
  if (!n || !t) return;
  $("ds-frame").src = `/api/datasets/${encodeURIComponent(n)}/trajectories/${encodeURIComponent(t)}/frames/${i}.png`;
}
$("ds-name").addEventListener("change", loadTrajs);
$("ds-traj").addEventListener("change", previewFrame);
$("ds-t").addEventListener("change", previewFrame);
$("ds-start").addEventListener("click", async () => {
  try { await api("PUT", `/api/workspaces/${state.ws}/dataset-start`, { name: $("ds-name").value, traj: $("ds-traj").value, t: readField($("ds-t")) }); }
  catch (e) { $("ds-info").textContent = e instanceof FormError ? `Not sent: ${e.message}` : e.message; }
});
$("ds-clear").addEventListener("click", () => api("DELETE", `/api/workspaces/${state.ws}/dataset-start`).catch((e) => { $("ds-info").textContent = e.message; }));
$("ds-replay").addEventListener("click", async () => {
  const say = (m) => { $("ds-info").textContent = m; };
  try { const steps = readField($("ds-steps")); if (!(await pushSettings(say))) return;
    const j = await act("POST", `/api/workspaces/${state.ws}/replay`, { steps }, say);
    state.jobId = j.id; say(`replaying: position ${j.position}, ETA ${(j.eta_s || 0).toFixed(1)} s`);
  } catch (e) { say(e instanceof FormError ? `Not sent: ${e.message}` : e.message); }
});
async function refreshDatasetStart(ws) {
  const ref = ws.dataset;
  if (!ref) { if (state.dsTraj) $("ds-info").textContent = "start: a pose on the map (no dataset frame)";
    state.dsTraj = null; state.dsMapless = false; return; }
  if (!state.dsTraj || state.dsTraj.dataset !== ref.name || state.dsTraj.name !== ref.traj)
    state.dsTraj = await api("GET", `/api/datasets/${encodeURIComponent(ref.name)}/trajectories/${encodeURIComponent(ref.traj)}`);
  state.dsMapless = !state.dsTraj.map;
  $("ds-info").textContent = `start: ${ref.name} / ${ref.traj}, frame ${ref.t} of ${state.dsTraj.length}; context = its recorded frames; ` +
    `truth = ${state.dsTraj.map ? "the oracle render of its map (" + state.dsTraj.map.name + ")" : "the nearest recorded frame (by pose)"} for a drawn path, the recorded frames for a replay`;
  $("ds-frame").src = `/api/datasets/${encodeURIComponent(ref.name)}/trajectories/${encodeURIComponent(ref.traj)}/frames/${ref.t}.png`;
}

// ------------------------------------------------------------------------------------- A/B
function abArm(side) {   // a FormError when its steps or the shared seed is out of its limits
  const v = readFields({ steps: $(`ab-${side}-steps`), seed: [$("seed"), { optional: true }] });
  return { model: $(`ab-${side}-model`).value || null, settings: { sampler: $(`ab-${side}-sampler`).value,
    steps: v.steps, timestep_spacing: $(`ab-${side}-spacing`).value || null, time_skip: parseInt($("time-skip").value, 10),
    block: parseInt($("block").value, 10), seed: v.seed } };
}
$("ab-run").addEventListener("click", async () => {
  const say = (m) => { $("ab-info").textContent = m; };
  try { const j = await act("POST", `/api/workspaces/${state.ws}/ab`, { a: abArm("a"), b: abArm("b") }, say);
    state.jobId = j.id; say(`A/B queued: position ${j.position}, ETA ${(j.eta_s || 0).toFixed(1)} s…`);
  } catch (e) { say(e instanceof FormError ? `Not sent: ${e.message}` : e.message); }
});
async function loadAB(id) {
  const r = await api("GET", `/api/ab/${id}`); state.ab = r;
  const fill = (urls, row) => { const el = $(row); el.innerHTML = ""; (urls || []).forEach((u, i) => { const img = new Image(); img.src = u; img.title = `step ${i + 1}`; el.appendChild(img); }); };
  fill(r.a.rollout.images.pred, "ab-strip-a"); fill(r.b.rollout.images.pred, "ab-strip-b"); fill(r.a.rollout.images.truth, "ab-strip-truth");
  $("ab-truth-label").textContent = truthLabel(r.truth);
  const s = r.summary, f = (v) => (v === null || v === undefined ? "–" : v.toFixed(2));
  $("ab-info").textContent = `A: ${r.a.label} — mean PSNR ${f(s.mean_psnr_a)} dB · B: ${r.b.label} — mean PSNR ${f(s.mean_psnr_b)} dB` +
    (s.closer_to_truth ? ` · closer to the truth: ${s.closer_to_truth.toUpperCase()}` : "") + ` · A vs B ${f(s.mean_psnr_a_vs_b)} dB`;
  charts.drawABCurve($("ab-curve"), state.ab);
}

boot().catch((e) => toast(e.message, true));
