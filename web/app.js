// NWM Explorer page: 2D panels around the viser scene. No build step, nothing from the internet.
// Start-up only: each panel's module (imported below) wires its own controls.
import { api } from "./api.js";
import { offerRestore, watchServer } from "./connection.js";
import { loadDatasets } from "./datasets.js";
import { setUpDrive } from "./drive.js";
import { followEvents } from "./events.js";
import { setLimits } from "./forms.js";
import { drawMinimapOverlay } from "./minimap.js";
import { loadModels, refreshModel } from "./models.js";
import { $, state, toast } from "./page.js";
import { loadPresets } from "./planning.js";
import { watchReadiness } from "./readiness.js";
import { forgetNavigation } from "./navigation.js";
import { clearRollout, knobSettings, pushSettings } from "./rollout.js";
import { openSessionFromUrl, refreshSessions } from "./sessions.js";
import { refreshWorkspace } from "./workspace.js";
import "./ab.js";

// The menus of settings list what the API accepts (GET /api/options), not a copy kept here.
async function loadOptions() {
  const opts = await api("GET", "/api/options");
  setLimits(opts.limits);
  state.limits = opts.limits;
  document.querySelectorAll("select[data-options]").forEach((sel) => {
    sel.innerHTML = "";
    if (sel.hasAttribute("data-model-default")) sel.add(new Option("model default", ""));
    opts[sel.dataset.options].forEach((name) => sel.add(new Option(name, name)));
    const fallback = sel.dataset.options === "samplers" ? opts.defaults.sampler : sel.options[0].value;
    sel.value = sel.dataset.initial ?? fallback;
  });
  // The A/B arms start at the server's default steps, as a rollout does (not a copy kept in the page).
  ["ab-a-steps", "ab-b-steps"].forEach((id) => {
    $(id).value = opts.defaults.steps;
  });
}

// This tab's workspace: kept for the tab's life (a reload keeps it), created on the first visit.
async function workspaceId() {
  let wid = sessionStorage.getItem("nwm-ws");
  if (!wid) {
    wid = (await api("POST", "/api/workspaces")).id;
    sessionStorage.setItem("nwm-ws", wid);
  }
  return wid;
}

// The scene's client connects once; after a restart it needs the new server's scene.
function reloadScene() {
  const proto = location.protocol === "https:" ? "wss:" : "ws:";
  $("scene").src = `/viser/?websocket=${proto}//${location.host}/viser/ws/${state.ws}`;
}

// A restarted server knows nothing of this page: its menus, model, datasets and this tab's workspace come anew,
// and what the tab had drawn is offered back.
async function afterRestart() {
  const before = state.wsState;
  state.pushed = null;
  clearRollout(); // its frames and ids were the server's before
  forgetNavigation();
  watchReadiness();
  await loadFromServer();
  reloadScene();
  offerRestore(before, pushSettings);
}

// What the page shows of the server: its menus and limits, the model, the presets, this tab's workspace, the
// datasets and the saved sessions.
async function loadFromServer() {
  await loadOptions();
  await refreshModel();
  loadModels();
  await loadPresets();
  await refreshWorkspace();
  loadDatasets();
  refreshSessions();
}

// Back after an outage of the same server: what changed meanwhile.
async function afterOutage() {
  watchReadiness();
  await refreshWorkspace();
}

async function boot() {
  const auth = await api("GET", "/api/auth");
  if (auth.token_required && !auth.authorised) {
    $("login").hidden = false;
    return;
  }
  $("app").hidden = false;
  watchReadiness();
  state.ws = await workspaceId();
  reloadScene();
  await loadFromServer();
  $("ws-badge").textContent = "workspace " + state.ws;
  followEvents(watchServer({ onRestart: afterRestart, onBack: afterOutage }));
  await openSessionFromUrl();
}

$("login-form").addEventListener("submit", async (ev) => {
  ev.preventDefault();
  try {
    await api("POST", "/api/auth", { token: $("token").value });
    location.reload();
  } catch (e) {
    $("login-msg").textContent = e.message;
  }
});

setUpDrive(
  () => state.ws,
  knobSettings,
  () => state.ready,
  (pose) => {
    // the drive's pose on the minimap, its trail since the last reset (null: reset)
    const from = state.drive ? state.drive.trail : [[state.wsState.start.x, state.wsState.start.y]];
    state.drive = pose ? { pose, trail: [...from, pose] } : null;
    drawMinimapOverlay();
  },
);
boot().catch((e) => toast(e.message, true));
