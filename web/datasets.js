// Start from a dataset's recorded frame and replay its recorded trajectory through the model.
import { act } from "./readiness.js";
import { api } from "./api.js";
import { FormError, readField } from "./forms.js";
import { $, state } from "./page.js";
import { pushSettings } from "./rollout.js";

const say = (m) => {
  $("ds-info").textContent = m;
};
const notSent = (e) => say(e instanceof FormError ? `Not sent: ${e.message}` : e.message);
const datasetUrl = (name, traj) =>
  `/api/datasets/${encodeURIComponent(name)}/trajectories` + (traj ? `/${encodeURIComponent(traj)}` : "");

export function truthLabel(t) {
  const labels = { recorded: "recorded frames", nearest_recorded: "nearest recorded", none: "no truth" };
  return labels[t && t.kind] || "truth (oracle)";
}

export async function loadDatasets() {
  try {
    const d = await api("GET", "/api/datasets");
    const sel = $("ds-name");
    sel.innerHTML = "";
    state.datasets = {};
    d.datasets.forEach((x) => {
      state.datasets[x.name] = x;
      sel.add(new Option(x.name + (x.error ? " (unusable)" : x.has_maps ? " (with maps)" : " (no maps)"), x.name));
    });
    ["ds-start", "ds-replay", "ds-clear"].forEach((id) => {
      $(id).disabled = !d.datasets.length;
    });
    if (!d.datasets.length) {
      say("No datasets configured: start the server with --dataset NAME=DIR (or datasets: in its config)");
      return;
    }
    await loadTrajs();
  } catch (e) {
    say(e.message);
  }
}

async function loadTrajs() {
  const name = $("ds-name").value;
  if (!name) return;
  try {
    const r = await api("GET", `${datasetUrl(name)}?limit=500`);
    const sel = $("ds-traj");
    sel.innerHTML = "";
    r.trajectories.forEach((t) => sel.add(new Option(`${t.name} (${t.split}, ${t.length} frames)`, t.name)));
    previewFrame();
  } catch (e) {
    say(e.message);
  }
}

function previewFrame() {
  const n = $("ds-name").value,
    t = $("ds-traj").value;
  let i;
  try {
    i = readField($("ds-t"));
  } catch (e) {
    return;
  }
  if (n && t) $("ds-frame").src = `${datasetUrl(n, t)}/frames/${i}.png`;
}
$("ds-name").addEventListener("change", loadTrajs);
$("ds-traj").addEventListener("change", previewFrame);
$("ds-t").addEventListener("change", previewFrame);

$("ds-start").addEventListener("click", async () => {
  try {
    const body = { name: $("ds-name").value, traj: $("ds-traj").value, t: readField($("ds-t")) };
    await api("PUT", `/api/workspaces/${state.ws}/dataset-start`, body);
  } catch (e) {
    notSent(e);
  }
});
$("ds-clear").addEventListener("click", () =>
  api("DELETE", `/api/workspaces/${state.ws}/dataset-start`).catch(notSent),
);
$("ds-replay").addEventListener("click", async () => {
  try {
    const steps = readField($("ds-steps"));
    if (!(await pushSettings(say))) return;
    const j = await act("POST", `/api/workspaces/${state.ws}/replay`, { steps }, say);
    state.jobId = j.id;
    say(`replaying: position ${j.position}, ETA ${(j.eta_s || 0).toFixed(1)} s`);
  } catch (e) {
    notSent(e);
  }
});

// The workspace's dataset start, if any: its trajectory (for the minimap) and what its truth will be.
export async function refreshDatasetStart(ws) {
  const ref = ws.dataset;
  if (!ref) {
    if (state.dsTraj) say("start: a pose on the map (no dataset frame)");
    state.dsTraj = null;
    state.dsMapless = false;
    return;
  }
  if (!state.dsTraj || state.dsTraj.dataset !== ref.name || state.dsTraj.name !== ref.traj)
    state.dsTraj = await api("GET", datasetUrl(ref.name, ref.traj));
  const map = state.dsTraj.map;
  state.dsMapless = !map;
  const truth = map ? `the oracle render of its map (${map.name})` : "the nearest recorded frame (by pose)";
  say(
    `start: ${ref.name} / ${ref.traj}, frame ${ref.t} of ${state.dsTraj.length}; context = its recorded frames; ` +
      `truth = ${truth} for a drawn path, the recorded frames for a replay`,
  );
  $("ds-frame").src = `${datasetUrl(ref.name, ref.traj)}/frames/${ref.t}.png`;
}
