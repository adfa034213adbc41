// The minimap: the map from above with the start, the drawn path, the goal, the forbidden zones and a plan's fan
// drawn over it, and its tools (click: waypoint, start, goal; drag: a forbidden rectangle or circle).
import { api } from "./api.js";
import { drawOther } from "./compare.js";
import { drawNavigation } from "./navigation.js";
import { $, state, toast } from "./page.js";
import { drawFan } from "./ranking.js";

// A view of the map: a square canvas of SIZE pixels showing ``bounds`` (x0, y0, x1, y1) in a margin of MARGIN
// pixels, world <-> canvas pixels. The minimap shows the map's bounds (as its image, /minimap.png, draws them);
// the plan view beside the ranking table shows the plan's own extent, at a scale where its fan can be told apart.
const SIZE = 256,
  MARGIN = 8,
  HIRES = 1024; // the minimap image the plan view crops: fine enough for a 4x zoom
function projection([xmin, ymin, xmax, ymax], size = SIZE) {
  const s = (size - 2 * MARGIN) / Math.max(xmax - xmin, ymax - ymin);
  return {
    s,
    toPx: (x, y) => [MARGIN + (x - xmin) * s, size - MARGIN - (y - ymin) * s, s],
    toMap: (px, py) => [xmin + (px - MARGIN) / s, ymin + (size - MARGIN - py) / s],
  };
}
const mapProjection = () => projection(state.map.bounds);

// The plan's extent: its start, goal and every candidate's poses, with a metre around them, as a square.
function planBounds(plan) {
  const pts = [plan.start, plan.goal, ...plan.candidates.flatMap((c) => c.poses)];
  const xs = pts.map((p) => p[0]),
    ys = pts.map((p) => p[1]);
  const cx = (Math.min(...xs) + Math.max(...xs)) / 2,
    cy = (Math.min(...ys) + Math.max(...ys)) / 2;
  const half = Math.max(Math.max(...xs) - Math.min(...xs), Math.max(...ys) - Math.min(...ys)) / 2 + 1.0;
  return [cx - half, cy - half, cx + half, cy + half];
}

const square = (g, colour, [px, py], half) => {
  g.fillStyle = colour;
  g.fillRect(px - half, py - half, 2 * half, 2 * half);
};

function drawDatasetPoses(g, ws, toPx) {
  state.dsTraj.poses.forEach(([x, y], i) => {
    const p = toPx(x, y);
    square(g, "rgba(110,110,140,.8)", p, 1);
    if (i === ws.dataset.t) {
      g.strokeStyle = "#7c3aed";
      g.lineWidth = 2;
      g.strokeRect(p[0] - 4, p[1] - 4, 8, 8);
    }
  });
}

function drawZones(g, ws, toPx) {
  g.fillStyle = "rgba(230,30,30,.4)";
  (ws.forbidden || []).forEach(([x0, y0, x1, y1]) => {
    const [a, b] = toPx(x0, y1),
      [c, d] = toPx(x1, y0);
    g.fillRect(a, b, c - a, d - b);
  });
  (ws.circles || []).forEach(([cx, cy, r]) => {
    const [px, py, s] = toPx(cx, cy);
    g.beginPath();
    g.arc(px, py, r * s, 0, 7);
    g.fill();
  });
}

// The drawn path, and its resampled frames: red where one enters a forbidden zone, orange where it crosses a wall.
function drawPath(g, ws, toPx) {
  g.strokeStyle = "#f0c828";
  g.lineWidth = 2;
  g.beginPath();
  [[ws.start.x, ws.start.y], ...ws.waypoints].forEach(([x, y], i) => {
    const [px, py] = toPx(x, y);
    i ? g.lineTo(px, py) : g.moveTo(px, py);
  });
  g.stroke();
  if (!state.path) return;
  const bad = new Set(state.path.violations || []),
    walls = new Set(state.path.walls || []);
  state.path.poses.forEach(([x, y], i) => {
    const p = toPx(x, y);
    if (bad.has(i)) square(g, "#ff0000", p, 3);
    else if (walls.has(i)) square(g, "#ff8c00", p, 3);
    else square(g, "#111", p, 1);
  });
}

function drawStartAndGoal(g, ws, toPx) {
  const [sx, sy] = toPx(ws.start.x, ws.start.y);
  g.fillStyle = g.strokeStyle = "#000";
  g.beginPath();
  g.arc(sx, sy, 4, 0, 7);
  g.fill();
  g.beginPath();
  g.moveTo(sx, sy);
  g.lineTo(sx + 12 * Math.cos(ws.start.yaw), sy - 12 * Math.sin(ws.start.yaw));
  g.stroke();
  if (ws.goal) square(g, "#c81ec8", toPx(ws.goal[0], ws.goal[1]), 4);
}

// Where the live drive stands (state.drive: its pose and the poses it drove through), in blue.
function drawDrive(g, toPx) {
  const d = state.drive;
  if (!d) return;
  g.strokeStyle = g.fillStyle = "#2563eb";
  g.lineWidth = 2;
  g.beginPath();
  d.trail.forEach(([x, y], i) => (i ? g.lineTo(...toPx(x, y).slice(0, 2)) : g.moveTo(...toPx(x, y).slice(0, 2))));
  g.stroke();
  const [x, y, yaw] = d.pose,
    [px, py] = toPx(x, y);
  g.beginPath();
  g.moveTo(px + 9 * Math.cos(yaw), py - 9 * Math.sin(yaw));
  g.lineTo(px + 5 * Math.cos(yaw + 2.4), py - 5 * Math.sin(yaw + 2.4));
  g.lineTo(px + 5 * Math.cos(yaw - 2.4), py - 5 * Math.sin(yaw - 2.4));
  g.fill();
  g.lineWidth = 1;
}

// What a view draws over its background: the zones, the drawn path, the start and goal, and a plan's fan.
function drawOverlay(g, ws, toPx) {
  if (ws.dataset && state.dsTraj) drawDatasetPoses(g, ws, toPx);
  drawZones(g, ws, toPx);
  drawPath(g, ws, toPx);
  drawStartAndGoal(g, ws, toPx);
  if (state.plan && state.plan.candidates) drawFan(g, state.plan, state.selected, toPx);
  if (state.other) drawOther(g, state.other, toPx); // on top: it may share a line with the fan
  drawNavigation(g, toPx);
  drawDrive(g, toPx);
}

function clearCanvas(id) {
  const c = $(id);
  c.width = c.height = SIZE;
  return c.getContext("2d");
}

export function drawMinimapOverlay() {
  const g = clearCanvas("minimap-overlay"),
    ws = state.wsState;
  if (!ws || !state.map) return;
  drawOverlay(g, ws, mapProjection().toPx);
  if (state.drag && state.drag.preview) state.drag.preview(g); // a zone being dragged, in the minimap's pixels
  drawPlanView();
}

// The plan view: the map's image cropped to the plan's extent, the same drawing over it.
function drawPlanView() {
  const ws = state.wsState,
    plan = state.plan && state.plan.candidates ? state.plan : null;
  $("plan-view").hidden = !plan || !state.map || state.map.mapless;
  if ($("plan-view").hidden) return;
  const g = clearCanvas("plan-view"),
    view = projection(planBounds(plan));
  const image = hiresMinimap();
  if (image.complete && image.naturalWidth) {
    // the canvas's corners in the world, then in the image's pixels (drawn by the same rule at HIRES)
    const [x0, y1] = view.toMap(0, 0),
      [x1, y0] = view.toMap(SIZE, SIZE);
    const hires = projection(state.map.bounds, HIRES);
    const [ix0, iy0] = hires.toPx(x0, y1),
      [ix1, iy1] = hires.toPx(x1, y0);
    g.fillStyle = "rgb(40,40,40)";
    g.fillRect(0, 0, SIZE, SIZE);
    g.drawImage(image, ix0, iy0, ix1 - ix0, iy1 - iy0, 0, 0, SIZE, SIZE);
  }
  drawOverlay(g, ws, view.toPx);
  $("plan-view").title = `the plan's extent, ${(SIZE / view.s).toFixed(1)} m across (the minimap shows the whole map)`;
}

// The map's image at HIRES pixels, loaded once per map; the plan view is drawn again once it has arrived.
function hiresMinimap() {
  const url = `/api/worlds/${state.map.family}/${state.map.seed}/minimap.png?size=${HIRES}`;
  if (!state.hires || state.hires.dataset.url !== url) {
    state.hires = new Image();
    state.hires.dataset.url = url;
    state.hires.onload = () => drawPlanView();
    state.hires.src = url;
  }
  return state.hires;
}

export function zoneInfo() {
  const ws = state.wsState;
  if (!ws) return;
  const nz = (ws.forbidden || []).length + (ws.circles || []).length,
    bad = (state.path && state.path.violations) || [];
  let t = nz ? `${nz} forbidden zone${nz > 1 ? "s" : ""}` : "no forbidden zones";
  if (nz && state.path && state.path.poses.length)
    t += bad.length
      ? ` · ⚠ the drawn path enters a zone at ${bad.length} frame(s) (red)`
      : " · the drawn path avoids them";
  if (state.plan && state.plan.candidates) {
    const v = state.plan.candidates.filter((k) => !k.feasible).length;
    t += ` · ${v}/${state.plan.candidates.length} candidates violate a constraint (grey, dashed)`;
  }
  $("zone-info").textContent = t;
  $("zone-info").className = bad.length ? "warn" : "muted";
}

// ------------------------------------------------------------------------------------- tools
function evMap(ev) {
  const r = $("minimap-overlay").getBoundingClientRect();
  const px = ((ev.clientX - r.left) * SIZE) / r.width,
    py = ((ev.clientY - r.top) * SIZE) / r.height;
  return { px, py, xy: mapProjection().toMap(px, py) };
}

async function putZones(zones, circles) {
  await api("PUT", `/api/planning/workspaces/${state.ws}/forbidden`, {
    zones: zones.map(([xmin, ymin, xmax, ymax]) => ({ xmin, ymin, xmax, ymax })),
    circles: circles.map(([x, y, radius]) => ({ x, y, radius })),
  });
}

const HEADING_DRAG_M = 0.15; // a start's drag shorter than this is a click

// A dashed outline of the zone being dragged, from the press (p0) to the pointer (p1); a start's heading arrow.
const PREVIEWS = {
  start: (g, a, b) => {
    g.beginPath();
    g.arc(a.px, a.py, 5, 0, 7);
    g.moveTo(a.px, a.py);
    g.lineTo(b.px, b.py);
    g.stroke();
  },
  rect: (g, a, b) =>
    g.strokeRect(Math.min(a.px, b.px), Math.min(a.py, b.py), Math.abs(b.px - a.px), Math.abs(b.py - a.py)),
  circle: (g, a, b) => {
    g.beginPath();
    g.arc(a.px, a.py, Math.hypot(b.px - a.px, b.py - a.py), 0, 7);
    g.stroke();
  },
};

$("minimap-overlay").addEventListener("mousedown", (ev) => {
  if (!state.map) return;
  ev.preventDefault();
  const p0 = evMap(ev),
    tool = $("map-tool").value;
  state.drag = { tool, p0, p1: p0 };
  const outline = PREVIEWS[tool];
  if (outline)
    state.drag.preview = (g) => {
      g.strokeStyle = "#dc2626";
      g.lineWidth = 2;
      g.setLineDash([4, 3]);
      outline(g, state.drag.p0, state.drag.p1);
      g.setLineDash([]);
    };
});
$("minimap-overlay").addEventListener("mousemove", (ev) => {
  if (!state.drag) return;
  state.drag.p1 = evMap(ev);
  if (state.drag.preview) drawMinimapOverlay();
});

// What a release does with each tool; a string is a message for a drag too small to mean a zone.
const TOOLS = {
  waypoint: (ws, [x, y]) => api("POST", `/api/workspaces/${state.ws}/waypoints`, { x, y }),
  start: (ws, [x, y], [x1, y1]) => {
    const dragged = Math.hypot(x1 - x, y1 - y) > HEADING_DRAG_M; // a click keeps the heading, a drag sets it
    const yaw = dragged ? Math.atan2(y1 - y, x1 - x) : ws.start.yaw;
    return api("PATCH", `/api/workspaces/${state.ws}`, { start: { x, y, yaw } });
  },
  goal: (ws, [x, y]) => {
    const last = ws.waypoints.length ? ws.waypoints[ws.waypoints.length - 1] : [ws.start.x, ws.start.y];
    return api("PATCH", `/api/workspaces/${state.ws}`, { goal: { x, y, yaw: Math.atan2(y - last[1], x - last[0]) } });
  },
  rect: (ws, [x0, y0], [x1, y1]) => {
    const r = [Math.min(x0, x1), Math.min(y0, y1), Math.max(x0, x1), Math.max(y0, y1)];
    if (r[2] - r[0] < 0.05 || r[3] - r[1] < 0.05) return "drag from one corner to the opposite one";
    return putZones([...(ws.forbidden || []), r], ws.circles || []);
  },
  circle: (ws, [x0, y0], [x1, y1]) => {
    const r = Math.hypot(x1 - x0, y1 - y0);
    if (r < 0.05) return "press at the centre and drag out the radius";
    return putZones(ws.forbidden || [], [...(ws.circles || []), [x0, y0, r]]);
  },
};

window.addEventListener("mouseup", async (ev) => {
  const d = state.drag;
  if (!d) return;
  state.drag = null;
  const p1 = d.preview ? d.p1 : evMap(ev);
  try {
    const told = await TOOLS[d.tool](state.wsState, d.p0.xy, p1.xy);
    if (typeof told === "string") $("zone-info").textContent = told;
  } catch (e) {
    toast(e.message, true);
    $("zone-info").textContent = e.message;
  }
  drawMinimapOverlay();
});
$("zones-clear").addEventListener("click", () => putZones([], []).catch((e) => toast(e.message, true)));
