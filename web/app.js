// NWM Explorer page: 2D panels around the viser scene. No build step, nothing from the internet.
"use strict";
const $ = (id) => document.getElementById(id);
// Show a value set through the API even when the menu does not list it (else it would read back as "").
function selectValue(id, value) {
  const el = $(id), v = String(value);
  if (![...el.options].some((o) => o.value === v)) el.add(new Option(v, v));
  el.value = v;
}
const state = { ws: null, wsState: null, rollout: null, frame: 0, map: null, jobId: null, plan: null, es: null };

async function api(method, url, body, raw) {
  const opts = { method, headers: {} };
  if (body !== undefined) {
    if (raw) { opts.body = body; } else { opts.body = JSON.stringify(body); opts.headers["content-type"] = "application/json"; }
  }
  const r = await fetch(url, opts);
  let data = null;
  try { data = await r.json(); } catch (e) { data = null; }
  if (!r.ok && r.status !== 202) {
    const msg = (data && data.detail) || r.statusText;
    const err = new Error(`${r.status}: ${msg}`); err.status = r.status; err.data = data;
    if (r.status === 503 && r.headers.get("retry-after")) err.message += ` (retry after ${r.headers.get("retry-after")} s)`;
    throw err;
  }
  return data;
}
function toast(msg, isErr) { const el = $("rollout-info"); el.textContent = msg; el.className = isErr ? "err" : "muted"; }

// ------------------------------------------------------------------------------------- start-up
async function boot() {
  const auth = await api("GET", "/api/auth");
  if (auth.token_required && !auth.authorised) { $("login").hidden = false; return; }
  $("app").hidden = false;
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
async function refreshModel() {
  for (let i = 0; i < 100; i++) {
    try { const card = await api("GET", "/api/models/current");
      $("model-badge").textContent = `model: ${card.name}` + (card.trained ? "" : " (untrained)");
      $("warning").hidden = !card.warning; $("warning").textContent = card.warning || "";
      state.card = card; renderCard(card); labelModelDefault(card); return;
    } catch (e) { await new Promise((r) => setTimeout(r, 300)); }
  }
}
async function refreshQueue() {
  try { const q = await api("GET", "/api/jobs"); $("queue-badge").textContent = `queue ${q.depth}/${q.capacity}`; } catch (e) { /* ignore */ }
}

// ------------------------------------------------------------------------------------- workspace state
async function refreshWorkspace() {
  const ws = await api("GET", `/api/workspaces/${state.ws}`);
  state.wsState = ws;
  $("family").value = ws.world.family; $("map-seed").value = ws.world.seed;
  $("sampler").value = ws.settings.sampler; $("steps").value = ws.settings.steps;
  $("spacing").value = ws.settings.timestep_spacing ?? "";
  selectValue("time-skip", ws.settings.time_skip); selectValue("block", ws.settings.block ?? 1);
  $("samples").value = ws.settings.samples;
  $("seed").value = ws.settings.seed === null ? "" : ws.settings.seed;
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
  const p = await api("GET", `/api/workspaces/${state.ws}/path`);
  state.path = p;
  $("path-info").textContent = `${ws.waypoints.length} waypoints → ${p.steps.length} frames → ${p.predictions} predictions`;
  $("cost").textContent = `cost ≈ ${p.cost_s.toFixed(1)} s (${p.predictions} predictions${ws.settings.block > 1 ? ` in hops of ${ws.settings.block}` : ""} × ${ws.settings.steps} steps × ${ws.settings.samples} samples)`;
  drawMinimapOverlay(); zoneInfo();
  if (ws.rollout_id && (!state.rollout || state.rollout.id !== ws.rollout_id)) await loadRollout(ws.rollout_id, ws.frame);
}
function mapPx(x, y) {
  const [xmin, ymin, xmax, ymax] = state.map.bounds, size = 256, margin = 8;
  const s = (size - 2 * margin) / Math.max(xmax - xmin, ymax - ymin);
  return [margin + (x - xmin) * s, size - margin - (y - ymin) * s, s];
}
function pxMap(px, py) {
  const [xmin, ymin, xmax, ymax] = state.map.bounds, size = 256, margin = 8;
  const s = (size - 2 * margin) / Math.max(xmax - xmin, ymax - ymin);
  return [xmin + (px - margin) / s, ymin + (size - margin - py) / s];
}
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
  if (state.path) { const bad = new Set(state.path.violations || []);
    state.path.poses.forEach(([x, y], i) => { const [px, py] = mapPx(x, y);
      if (bad.has(i)) { g.fillStyle = "#ff0000"; g.fillRect(px - 3, py - 3, 6, 6); } else { g.fillStyle = "#111"; g.fillRect(px - 1, py - 1, 2, 2); } }); }
  const [sx, sy] = mapPx(ws.start.x, ws.start.y);
  g.fillStyle = "#000"; g.beginPath(); g.arc(sx, sy, 4, 0, 7); g.fill();
  g.strokeStyle = "#000"; g.beginPath(); g.moveTo(sx, sy); g.lineTo(sx + 12 * Math.cos(ws.start.yaw), sy - 12 * Math.sin(ws.start.yaw)); g.stroke();
  if (ws.goal) { const [gx, gy] = mapPx(ws.goal[0], ws.goal[1]); g.fillStyle = "#c81ec8"; g.fillRect(gx - 4, gy - 4, 8, 8); }
  if (state.plan && state.plan.candidates) drawFanOnMinimap(g);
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
  es.addEventListener("model", () => { refreshModel(); loadModels(); });
  es.addEventListener("ab_done", (e) => loadAB(JSON.parse(e.data).ab_id));
  es.addEventListener("ab_failed", (e) => { const d = JSON.parse(e.data); $("ab-info").textContent = `A/B ${d.status}: ${d.error}`; });
  es.addEventListener("rollout_started", (e) => { const d = JSON.parse(e.data);
    state.expected = d.n; $("progress").value = 0; $("cancel").disabled = false; toast(`rolling out ${d.n} predictions, seed ${d.seed}…`); });
  es.addEventListener("rollout_frame", (e) => { const d = JSON.parse(e.data); $("progress").value = (d.step + 1) / (state.expected || 1); });
  es.addEventListener("rollout_done", async (e) => { const d = JSON.parse(e.data); $("progress").value = 1; $("cancel").disabled = true;
    const f = state.pendingFrame || 0; state.pendingFrame = 0; await loadRollout(d.rollout_id, f);
    if (f) api("POST", `/api/workspaces/${state.ws}/frame`, { frame: f }).catch(() => {}); });
  es.addEventListener("rollout_failed", (e) => { const d = JSON.parse(e.data); $("cancel").disabled = true; toast(`rollout ${d.status}: ${d.error}`, true); });
  es.addEventListener("frame", (e) => selectFrame(JSON.parse(e.data).frame, false));
  es.addEventListener("session_saved", () => refreshSessions());
  ["rank_done", "plan_done", "plan_progress", "plan_failed"].forEach((t) => es.addEventListener(t, (e) => onPlanEvent(t, JSON.parse(e.data))));
}

// ------------------------------------------------------------------------------------- rollouts
function knobSettings() {
  const seed = $("seed").value === "" ? null : parseInt($("seed").value, 10);
  return { sampler: $("sampler").value, steps: parseInt($("steps").value, 10), timestep_spacing: $("spacing").value || null,
           time_skip: parseInt($("time-skip").value, 10),
           block: parseInt($("block").value, 10), samples: parseInt($("samples").value, 10), seed };
}
async function pushSettings() {
  try { await api("PATCH", `/api/workspaces/${state.ws}`, { settings: knobSettings() }); } catch (e) { toast(e.message, true); }
}
["sampler", "steps", "spacing", "time-skip", "block", "samples", "seed"].forEach((id) => $(id).addEventListener("change", pushSettings));
$("speed").addEventListener("change", async () => { $("speed-v").textContent = Number($("speed").value).toFixed(1);
  await api("PATCH", `/api/workspaces/${state.ws}`, { speed: parseFloat($("speed").value) }).catch((e) => toast(e.message, true)); });
$("rollout").addEventListener("click", async () => {
  try { await pushSettings(); const j = await api("POST", `/api/workspaces/${state.ws}/rollout`);
    state.jobId = j.id; $("job-info").textContent = j.status === "done" ? (j.cached ? "cached" : "done") : `position ${j.position}, ETA ${j.eta_s.toFixed(1)} s`;
  } catch (e) { toast(e.message, true); }
});
$("cancel").addEventListener("click", async () => { if (state.jobId) await api("DELETE", `/api/jobs/${state.jobId}`).catch(() => {}); });
$("undo").addEventListener("click", () => api("DELETE", `/api/workspaces/${state.ws}/waypoints/last`).catch((e) => toast(e.message, true)));
$("clear").addEventListener("click", () => api("DELETE", `/api/workspaces/${state.ws}/waypoints`).catch((e) => toast(e.message, true)));
$("load-map").addEventListener("click", () => api("PATCH", `/api/workspaces/${state.ws}`,
  { world: { family: $("family").value, seed: parseInt($("map-seed").value, 10) } }).catch((e) => toast(e.message, true)));
$("random-start").addEventListener("click", () => api("POST", `/api/workspaces/${state.ws}/random-start`).catch((e) => toast(e.message, true)));

async function loadRollout(id, frame) {
  const r = await api("GET", `/api/rollouts/${id}`);
  state.rollout = r;
  const mk = (urls, row) => { const el = $(row); el.innerHTML = "";
    (urls || []).forEach((u, i) => { const img = new Image(); img.src = u; img.dataset.i = i; img.title = `step ${i + 1}`;
      img.addEventListener("click", () => api("POST", `/api/workspaces/${state.ws}/frame`, { frame: i }).catch(() => {}));
      el.appendChild(img); }); };
  $("truth-label").textContent = truthLabel(r.truth);
  mk(r.images.pred, "strip-pred"); mk(r.images.truth, "strip-truth"); mk(r.images.diff, "strip-diff"); mk(r.images.context, "strip-context");
  $("strip-info").textContent = `${r.id} · seed ${r.seed} · ${r.settings.sampler}${r.settings.steps} ${r.settings.timestep_spacing} · skip ${r.time_skip}${r.settings.block > 1 ? ` · ${r.settings.block} per hop` : ""}`;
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
  drawErrorCurve();
  selectFrame(frame || 0, false);
}
function selectFrame(i, push) {
  const r = state.rollout; if (!r) return;
  i = Math.max(0, Math.min(i, r.n_predictions - 1)); state.frame = i;
  $("timeline").value = i; $("frame-label").textContent = `${i + 1}/${r.n_predictions}`;
  document.querySelectorAll(".strip img").forEach((img) => img.classList.toggle("sel", +img.dataset.i === i && img.parentElement.id !== "strip-context"));
  document.querySelectorAll("#actions tbody tr").forEach((tr) => tr.classList.toggle("sel", +tr.dataset.i === i));
  $("big-pred").src = r.images.pred[i];
  $("big-truth").src = r.images.truth ? r.images.truth[i] : ""; $("big-diff").src = r.images.diff ? r.images.diff[i] : "";
  drawErrorCurve();
  if (push) api("POST", `/api/workspaces/${state.ws}/frame`, { frame: i }).catch(() => {});
}
$("timeline").addEventListener("input", () => selectFrame(parseInt($("timeline").value, 10), true));

function drawErrorCurve() {
  const c = $("error-curve"), g = c.getContext("2d"), W = c.width, H = c.height, pad = 28;
  g.clearRect(0, 0, W, H); g.font = "10px sans-serif";
  const r = state.rollout; if (!r) return;
  const ps = r.metrics.psnr || [], ss = r.metrics.ssim || [], sp = r.metrics.spread || [];
  if (!ps.length) { g.fillStyle = "#6b7280"; g.fillText("no truth for this rollout (unknown environment)", 10, 20); return; }
  const n = ps.length, x = (i) => pad + (n === 1 ? 0 : i * (W - pad - 10) / (n - 1));
  const yP = (v) => H - pad - (Math.min(Math.max(v, 0), 40) / 40) * (H - pad - 10);
  const yS = (v) => H - pad - Math.min(Math.max(v, 0), 1) * (H - pad - 10);
  g.strokeStyle = "#ddd"; g.strokeRect(pad, 10, W - pad - 10, H - pad - 10);
  g.fillStyle = "#444"; g.fillText("40 dB", 0, 14); g.fillText("0", 16, H - pad); g.fillText("step →", W - 45, H - 8);
  const line = (vals, y, col) => { g.strokeStyle = col; g.fillStyle = col; g.lineWidth = 2; g.beginPath();
    vals.forEach((v, i) => (i ? g.lineTo(x(i), y(v)) : g.moveTo(x(i), y(v)))); g.stroke();
    vals.forEach((v, i) => { g.beginPath(); g.arc(x(i), y(v), 2.5, 0, 7); g.fill(); }); };
  line(ps, yP, "#dc2626"); line(ss, yS, "#2563eb");
  if (sp.length) line(sp.map((v) => v / 64), yS, "#9333ea");
  g.strokeStyle = "#f59e0b"; g.lineWidth = 1; g.beginPath(); g.moveTo(x(state.frame), 10); g.lineTo(x(state.frame), H - pad); g.stroke();
  g.fillStyle = "#dc2626"; g.fillText("PSNR (0–40 dB)", pad + 4, H - 12); g.fillStyle = "#2563eb"; g.fillText("SSIM (0–1)", pad + 100, H - 12);
  if (sp.length) { g.fillStyle = "#9333ea"; g.fillText("sample spread", pad + 170, H - 12); }
}

// ------------------------------------------------------------------------------------- live drive
["d-dx", "d-dy", "d-dyaw", "d-k"].forEach((id) => $(id).addEventListener("input", () => { $(id + "-v").textContent = $(id).value; }));
let driving = false;
async function drive(key) {
  if (driving) return; driving = true;
  const dx = parseFloat($("d-dx").value), dy = parseFloat($("d-dy").value), dyaw = parseFloat($("d-dyaw").value);
  const m = { i: [dx, 0, 0], k: [-Math.abs(dx), 0, 0], j: [0, 0, Math.abs(dyaw)], l: [0, 0, -Math.abs(dyaw)], u: [0, Math.abs(dy), 0], o: [0, -Math.abs(dy), 0] }[key];
  const t0 = performance.now();
  try {
    const r = await api("POST", "/api/drive/step", { workspace: state.ws, dx: m[0], dy: m[1], dyaw_deg: m[2], time_shift: parseInt($("d-k").value, 10) });
    $("drive-pred").src = "data:image/png;base64," + r.frame_png;
    if (r.truth_png) $("drive-truth").src = "data:image/png;base64," + r.truth_png;
    const rtt = performance.now() - t0;
    $("drive-info").innerHTML = `t=${r.t} · action (dx ${r.metric[0].toFixed(2)} m, dy ${r.metric[1].toFixed(2)} m, dyaw ${(r.metric[2] * 180 / Math.PI).toFixed(0)}°) → model (${r.action.map((v) => v.toFixed(2)).join(", ")})<br>` +
      `latency: server ${r.latency_ms.toFixed(0)} ms (model ${r.compute_ms.toFixed(0)} ms), round trip ${rtt.toFixed(0)} ms` + (r.metrics.psnr !== undefined ? ` · PSNR ${r.metrics.psnr.toFixed(1)} dB` : "");
  } catch (e) { $("drive-info").textContent = e.message; }
  driving = false;
}
document.addEventListener("keydown", (ev) => {
  if (ev.target && ["INPUT", "SELECT", "TEXTAREA"].includes(ev.target.tagName)) return;
  const k = ev.key.toLowerCase(); if ("ijklou".includes(k) && k.length === 1) { ev.preventDefault(); drive(k); }
});
document.querySelectorAll(".drive-keys button[data-key]").forEach((b) => b.addEventListener("click", () => drive(b.dataset.key)));
$("drive-reset").addEventListener("click", () => api("POST", "/api/drive/start", { workspace: state.ws, settings: knobSettings() })
  .then(() => { $("drive-info").textContent = "reset at the start pose"; }).catch((e) => { $("drive-info").textContent = e.message; }));

// ------------------------------------------------------------------------------------- upload
$("upload").addEventListener("change", async () => {
  const f = $("upload").files[0]; if (!f) return;
  try { const r = await api("POST", "/api/uploads", f, true);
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
  const ws = state.wsState, p = state.path;
  if (!p || !p.poses.length) { $("plan-info").textContent = "draw a path first: its end becomes the goal"; return; }
  const g = p.poses[p.poses.length - 1];
  await api("PATCH", `/api/workspaces/${state.ws}`, { goal: { x: g[0], y: g[1], yaw: g[2] } }).catch((e) => { $("plan-info").textContent = e.message; });
});
async function planRun(kind) {
  try { await pushSettings();
    const j = await api("POST", `/api/planning/workspaces/${state.ws}/${kind}`, { n: parseInt($("rank-n").value, 10), preset: $("preset").value || null });
    state.jobId = j.id; $("plan-info").textContent = `${kind}: position ${j.position}, ETA ${(j.eta_s || 0).toFixed(1)} s…`;
  } catch (e) { $("plan-info").textContent = e.message; }
}
$("rank").addEventListener("click", () => planRun("rank"));
$("plan").addEventListener("click", () => planRun("plan"));
async function onPlanEvent(type, d) {
  if (type === "plan_failed") { $("plan-info").textContent = `planning failed: ${d.error}`; return; }
  if (type === "plan_progress") { $("plan-info").textContent = `CEM iteration ${d.iteration + 1}: best energy ${Number(d.best).toFixed(3)}`; return; }
  const r = await api("GET", `/api/planning/results/${d.plan_id}`); state.plan = r;
  const viol = r.candidates.filter((k) => !k.feasible).length;
  $("plan-info").textContent = (r.message || `${r.candidates.length} candidates; best #${r.best}`) +
    (viol ? ` · ${viol} violate a constraint (grey)` : "");
  drawEnergyBars(); drawMinimapOverlay(); zoneInfo();
}
function drawEnergyBars() {
  const c = $("energy-bars"), g = c.getContext("2d"), W = c.width, H = c.height; g.clearRect(0, 0, W, H);
  const r = state.plan; if (!r) return;
  const es = r.candidates.map((k) => k.energy), fin = es.filter((e) => e !== null && isFinite(e));
  const lo = Math.min(...fin), hi = Math.max(...fin), n = es.length, bw = (W - 20) / n;
  const order = es.map((e, i) => i).sort((a, b) => (es[a] ?? 1e30) - (es[b] ?? 1e30));
  order.forEach((i, rank) => { const e = es[i], h = (e === null || !isFinite(e)) ? H - 20 : 10 + (hi <= lo ? 0 : (e - lo) / (hi - lo)) * (H - 40);
    g.fillStyle = `rgb(${r.candidates[i].colour})`; g.fillRect(10 + rank * bw, H - 10 - h, Math.max(bw - 2, 1), h);
    if (i === r.best) { g.strokeStyle = "#000"; g.lineWidth = 2; g.strokeRect(10 + rank * bw, H - 10 - h, Math.max(bw - 2, 1), h); } });
  g.fillStyle = "#333"; g.font = "10px sans-serif"; g.fillText(`energy (sorted; grey = violates a hard constraint)  lo ${lo.toFixed(3)} hi ${hi.toFixed(3)}`, 10, 10);
}
$("energy-bars").addEventListener("click", async (ev) => {   // click a bar: roll that candidate out
  const r = state.plan; if (!r) return;
  const c = ev.target, rect = c.getBoundingClientRect(), x = (ev.clientX - rect.left) * c.width / rect.width;
  const es = r.candidates.map((k) => k.energy), n = es.length, bw = (c.width - 20) / n;
  const order = es.map((e, i) => i).sort((a, b) => (es[a] ?? 1e30) - (es[b] ?? 1e30));
  const rank = Math.floor((x - 10) / bw); if (rank < 0 || rank >= n) return;
  try { await api("POST", `/api/planning/workspaces/${state.ws}/candidates/${order[rank]}/rollout`);
    $("plan-info").textContent = `rolling out candidate #${order[rank]} (rank ${rank + 1}, energy ${es[order[rank]] === null ? "inf" : es[order[rank]].toFixed(3)})`;
  } catch (e) { $("plan-info").textContent = e.message; }
});
function drawFanOnMinimap(g) {
  const r = state.plan;
  r.candidates.forEach((k, i) => { g.strokeStyle = `rgb(${k.colour})`; g.lineWidth = i === r.best ? 3 : 1;
    g.setLineDash(k.feasible === false ? [3, 3] : []); g.beginPath();
    [[r.start[0], r.start[1]], ...k.poses].forEach(([x, y], j) => { const [px, py] = mapPx(x, y); j ? g.lineTo(px, py) : g.moveTo(px, py); }); g.stroke(); });
  g.setLineDash([]);
}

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

// ------------------------------------------------------------------------------------- model card
function esc(v) { return String(v).replace(/[<>&"]/g, (c) => ({ "<": "&lt;", ">": "&gt;", "&": "&amp;", '"': "&quot;" }[c])); }
function renderCard(card) {
  const rows = [["name", card.name], ["source", card.source + (card.path ? ` (${card.path})` : "")], ["trained", card.trained]];
  const flat = (o, p) => Object.entries(o || {}).forEach(([k, v]) => { if (v && typeof v === "object" && !Array.isArray(v)) flat(v, p + k + ".");
    else rows.push([p + k, Array.isArray(v) ? JSON.stringify(v) : v]); });
  flat(card.config, ""); if (card.forward_ms_batch1 !== undefined) rows.push(["forward ms (batch 1)", card.forward_ms_batch1]);
  let html = `<table>${rows.map(([k, v]) => `<tr><td>${esc(k)}</td><td>${esc(v)}</td></tr>`).join("")}</table>`;
  const ms = card.metrics_summary || [];
  html += ms.length ? `<b>metrics</b> (checkpoints/${esc(card.name)}/metrics.json)<table class="metrics">${ms.map((m) => `<tr><td>${esc(m.name)}</td><td>${esc(m.value)}</td></tr>`).join("")}</table>`
    : `<div class="muted">no metrics shipped for this model${card.trained ? "" : " (untrained)"}</div>`;
  if (card.warning) html = `<div class="warn">${esc(card.warning)}</div>` + html;
  $("model-card").innerHTML = html; $("model-card").className = "";
}

// ------------------------------------------------------------------------------------- datasets
function truthLabel(t) { const k = t && t.kind; return k === "recorded" ? "real frames" : k === "nearest_recorded" ? "nearest recorded" : k === "none" ? "no truth" : "truth (oracle)"; }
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
  const n = $("ds-name").value, t = $("ds-traj").value, i = parseInt($("ds-t").value, 10) || 0; if (!n || !t) return;
  $("ds-frame").src = `/api/datasets/${encodeURIComponent(n)}/trajectories/${encodeURIComponent(t)}/frames/${i}.png`;
}
$("ds-name").addEventListener("change", loadTrajs);
$("ds-traj").addEventListener("change", previewFrame);
$("ds-t").addEventListener("change", previewFrame);
$("ds-start").addEventListener("click", () => api("PUT", `/api/workspaces/${state.ws}/dataset-start`,
  { name: $("ds-name").value, traj: $("ds-traj").value, t: parseInt($("ds-t").value, 10) || 0 }).catch((e) => { $("ds-info").textContent = e.message; }));
$("ds-clear").addEventListener("click", () => api("DELETE", `/api/workspaces/${state.ws}/dataset-start`).catch((e) => { $("ds-info").textContent = e.message; }));
$("ds-replay").addEventListener("click", async () => {
  try { await pushSettings(); const j = await api("POST", `/api/workspaces/${state.ws}/replay`, { steps: parseInt($("ds-steps").value, 10) || 8 });
    state.jobId = j.id; $("ds-info").textContent = `replaying: position ${j.position}, ETA ${(j.eta_s || 0).toFixed(1)} s`;
  } catch (e) { $("ds-info").textContent = e.message; }
});
async function refreshDatasetStart(ws) {
  const ref = ws.dataset;
  if (!ref) { state.dsTraj = null; state.dsMapless = false; return; }
  if (!state.dsTraj || state.dsTraj.dataset !== ref.name || state.dsTraj.name !== ref.traj)
    state.dsTraj = await api("GET", `/api/datasets/${encodeURIComponent(ref.name)}/trajectories/${encodeURIComponent(ref.traj)}`);
  state.dsMapless = !state.dsTraj.map;
  $("ds-info").textContent = `start: ${ref.name} / ${ref.traj}, frame ${ref.t} of ${state.dsTraj.length}; context = its recorded frames; ` +
    `truth = ${state.dsTraj.map ? "the oracle render of its map (" + state.dsTraj.map.name + ")" : "the nearest recorded frame (by pose)"}`;
  $("ds-frame").src = `/api/datasets/${encodeURIComponent(ref.name)}/trajectories/${encodeURIComponent(ref.traj)}/frames/${ref.t}.png`;
}

// ------------------------------------------------------------------------------------- A/B
function abArm(side) {
  const seed = $("seed").value === "" ? null : parseInt($("seed").value, 10);
  return { model: $(`ab-${side}-model`).value || null, settings: { sampler: $(`ab-${side}-sampler`).value,
    steps: parseInt($(`ab-${side}-steps`).value, 10), timestep_spacing: $(`ab-${side}-spacing`).value || null, time_skip: parseInt($("time-skip").value, 10),
    block: parseInt($("block").value, 10), seed } };
}
$("ab-run").addEventListener("click", async () => {
  try { const j = await api("POST", `/api/workspaces/${state.ws}/ab`, { a: abArm("a"), b: abArm("b") });
    state.jobId = j.id; $("ab-info").textContent = `A/B queued: position ${j.position}, ETA ${(j.eta_s || 0).toFixed(1)} s…`;
  } catch (e) { $("ab-info").textContent = e.message; }
});
async function loadAB(id) {
  const r = await api("GET", `/api/ab/${id}`); state.ab = r;
  const fill = (urls, row) => { const el = $(row); el.innerHTML = ""; (urls || []).forEach((u, i) => { const img = new Image(); img.src = u; img.title = `step ${i + 1}`; el.appendChild(img); }); };
  fill(r.a.rollout.images.pred, "ab-strip-a"); fill(r.b.rollout.images.pred, "ab-strip-b"); fill(r.a.rollout.images.truth, "ab-strip-truth");
  $("ab-truth-label").textContent = truthLabel(r.truth);
  const s = r.summary, f = (v) => (v === null || v === undefined ? "–" : v.toFixed(2));
  $("ab-info").textContent = `A: ${r.a.label} — mean PSNR ${f(s.mean_psnr_a)} dB · B: ${r.b.label} — mean PSNR ${f(s.mean_psnr_b)} dB` +
    (s.closer_to_truth ? ` · closer to the truth: ${s.closer_to_truth.toUpperCase()}` : "") + ` · A vs B ${f(s.mean_psnr_a_vs_b)} dB`;
  drawABCurve();
}
function drawABCurve() {
  const c = $("ab-curve"), g = c.getContext("2d"), W = c.width, H = c.height, pad = 28; g.clearRect(0, 0, W, H);
  const r = state.ab; if (!r) return; const cv = r.curves;
  const n = Math.max(cv.psnr_a.length, cv.psnr_b.length, cv.psnr_a_vs_b.length, 1);
  const x = (i) => pad + (n === 1 ? 0 : i * (W - pad - 10) / (n - 1)), y = (v) => H - pad - (Math.min(Math.max(v, 0), 40) / 40) * (H - pad - 10);
  g.strokeStyle = "#ddd"; g.strokeRect(pad, 10, W - pad - 10, H - pad - 10); g.font = "10px sans-serif"; g.fillStyle = "#444";
  g.fillText("40 dB", 0, 14); g.fillText("0", 16, H - pad); g.fillText("step →", W - 45, H - 8);
  const line = (vals, col, dash) => { if (!vals.length) return; g.strokeStyle = col; g.fillStyle = col; g.lineWidth = 2; g.setLineDash(dash || []); g.beginPath();
    vals.forEach((v, i) => (i ? g.lineTo(x(i), y(v)) : g.moveTo(x(i), y(v)))); g.stroke(); g.setLineDash([]);
    vals.forEach((v, i) => { g.beginPath(); g.arc(x(i), y(v), 2.5, 0, 7); g.fill(); }); };
  line(cv.psnr_a, "#dc2626"); line(cv.psnr_b, "#2563eb"); line(cv.psnr_a_vs_b, "#6b7280", [4, 3]);
  g.fillStyle = "#dc2626"; g.fillText("A vs truth (PSNR)", pad + 4, H - 12); g.fillStyle = "#2563eb"; g.fillText("B vs truth", pad + 110, H - 12);
  g.fillStyle = "#6b7280"; g.fillText("A vs B (dashed)", pad + 180, H - 12);
}

boot().catch((e) => toast(e.message, true));
