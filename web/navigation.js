// Closed-loop navigation to the goal: the Navigate button, and each step as the workspace's events tell it
// (navigate_started, _step, _done, _failed): the route's goal images, what each plan imagined beside what the robot
// then saw, the path driven and the collisions on the minimap, and a summary at the end.
import { act } from "./readiness.js";
import { api } from "./api.js";
import { drawMinimapOverlay } from "./minimap.js";
import { $, state } from "./page.js";

const say = (m) => {
  $("nav-info").textContent = m;
};

function busy(on) {
  $("navigate").disabled = on;
  $("nav-cancel").disabled = !on;
}

$("navigate").addEventListener("click", async () => {
  try {
    const j = await act("POST", `/api/navigation/workspaces/${state.ws}`, { planner: $("nav-planner").value }, say);
    state.navJob = j.id;
    busy(true);
    say(`navigation queued: position ${j.position}…`);
  } catch (e) {
    say(e.message);
  }
});
$("nav-cancel").addEventListener("click", () => {
  if (state.navJob) api("DELETE", `/api/jobs/${state.navJob}`).catch(() => {});
});

function image(url, title, cls) {
  const img = new Image();
  img.src = url;
  img.title = title;
  if (cls) img.className = cls;
  return img;
}

export function onNavigateEvent(type, d) {
  if (type === "navigate_started") return started(d);
  if (!state.nav || state.nav.id !== d.id) return;
  if (type === "navigate_step") return stepped(d);
  busy(false);
  state.navJob = null;
  if (type === "navigate_failed") return say(`navigation ${d.status}: ${d.error || "stopped"}`);
  const how = d.success
    ? `reached the goal (${d.final_error_m.toFixed(2)} m from it)`
    : `did not reach the goal: it ended ${d.final_error_m.toFixed(2)} m from it` +
      (d.arrived ? "" : " when its step budget ran out");
  const line =
    `${how} · ${d.steps} steps in ${d.n_plans} plans · ${d.collisions} collision${d.collisions === 1 ? "" : "s"} · ` +
    `driven ${d.path_m.toFixed(1)} m (${d.path_over_shortest.toFixed(2)}x the shortest) · ${d.seconds_per_plan.toFixed(2)} s per plan`;
  say(line);
  $("nav-summary").textContent = d.success ? "· reached" : "· not reached";
}

function started(d) {
  state.nav = { id: d.id, route: d.route, poses: [], bumps: [], subgoal: 0, t0: performance.now() };
  busy(true);
  $("nav-panel").hidden = false;
  $("nav-summary").textContent = `· ${d.planner}, route ${d.route_m} m, ${d.route.length} goal images`;
  $("nav-route").replaceChildren(...d.route_images.map((u, i) => image(u, `route node ${i}`)));
  $("nav-imagined").replaceChildren();
  $("nav-seen").replaceChildren();
  say(`navigating: a route of ${d.route.length} goal images over ${d.route_m} m, at most ${d.budget} steps…`);
  drawMinimapOverlay();
}

function stepped(d) {
  const nav = state.nav;
  if (!nav.poses.length) nav.poses.push(d.at);
  nav.poses.push(...d.executed);
  d.executed.forEach((p, i) => {
    if (d.collided[i]) nav.bumps.push(p);
  });
  nav.subgoal = d.subgoal;
  const bumped = d.collided.some((c) => c);
  const plan = d.index + 1;
  if (d.imagined) $("nav-imagined").append(image(d.imagined, `plan ${plan}: imagined at its end`));
  else
    $("nav-imagined").append(
      Object.assign(document.createElement("div"), { className: "none", title: "NoMaD alone imagines nothing" }),
    );
  $("nav-seen").append(
    image(d.seen, `plan ${plan}: seen` + (bumped ? " (bumped a wall)" : ""), bumped ? "bumped" : ""),
  );
  [...$("nav-route").children].forEach((img, i) => img.classList.toggle("sel", i === d.subgoal));
  ["nav-imagined", "nav-seen"].forEach((id) => {
    $(id).scrollLeft = $(id).scrollWidth;
  });
  say(
    `plan ${plan}: at node ${d.closest} → subgoal ${d.subgoal} of ${nav.route.length - 1} · step ${d.steps}/${d.budget}` +
      ` · ${d.collisions} collision${d.collisions === 1 ? "" : "s"}${bumped ? " (bumped a wall now)" : ""} · ${d.seconds.toFixed(2)} s` +
      timeLeft(nav, d, plan),
  );
  drawMinimapOverlay();
}

// The most the rest can take: the plans the step budget still allows at the pace of those so far (it stops sooner
// once it arrives).
function timeLeft(nav, d, plans) {
  const perPlan = (performance.now() - nav.t0) / 1000 / plans;
  const left = Math.ceil(Math.max(d.budget - d.steps, 0) / Math.max(d.executed.length, 1)) * perPlan;
  return left > 0 ? ` · at most ~${left.toFixed(0)} s left (${perPlan.toFixed(1)} s a plan; less if it arrives)` : "";
}

// The navigation on show no longer belongs to what the page shows (another map, model or server): it goes.
export function forgetNavigation() {
  state.nav = null;
  $("nav-panel").hidden = true;
  say("");
}

// What the minimap and the plan view draw of a navigation: the route's nodes, the path driven, the bumps.
export function drawNavigation(g, toPx) {
  const nav = state.nav;
  if (!nav) return;
  nav.route.forEach(([x, y], i) => {
    const [px, py] = toPx(x, y);
    g.fillStyle = i === nav.subgoal ? "#c81ec8" : "#f0c828";
    g.fillRect(px - 2, py - 2, 4, 4);
  });
  g.strokeStyle = "#2563eb";
  g.lineWidth = 2;
  g.beginPath();
  nav.poses.forEach(([x, y], i) => {
    const [px, py] = toPx(x, y);
    if (i) g.lineTo(px, py);
    else g.moveTo(px, py);
  });
  g.stroke();
  g.strokeStyle = "#dc2626";
  nav.bumps.forEach(([x, y]) => {
    const [px, py] = toPx(x, y);
    g.beginPath();
    g.moveTo(px - 3, py - 3);
    g.lineTo(px + 3, py + 3);
    g.moveTo(px + 3, py - 3);
    g.lineTo(px - 3, py + 3);
    g.stroke();
  });
}
