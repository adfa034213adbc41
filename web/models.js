// The hosted model: the checkpoint switcher, the badge and the model card.
import { api } from "./api.js";
import * as charts from "./charts.js";
import { $, state, toast } from "./page.js";
import { watchReadiness } from "./readiness.js";
import { forgetNavigation } from "./navigation.js";
import { clearRollout } from "./rollout.js";

// The knobs' "model default" names the hosted model's own spacing, which a request without one gets (the A/B
// arms may name other models, so theirs stays unnamed).
function labelModelDefault(card) {
  const first = $("spacing").options[0];
  if (first)
    first.textContent = card.default_timestep_spacing
      ? `model default (${card.default_timestep_spacing})`
      : "model default";
}

function fillModels(select, models, chosen, label) {
  select.innerHTML = "";
  models.forEach((m) => select.add(new Option(label(m), m.name)));
  select.value = chosen;
}

export async function loadModels() {
  try {
    const m = await api("GET", "/api/models");
    fillModels($("model-select"), m.models, m.current, (x) => x.name + (x.default ? " (default)" : ""));
    ["ab-a-model", "ab-b-model"].forEach((id) => {
      const keep = $(id).value;
      fillModels($(id), m.models, keep && m.models.some((x) => x.name === keep) ? keep : m.current, (x) => x.name);
    });
  } catch (e) {
    /* the menu keeps what it showed; the next model event fills it */
  }
}

// The switch runs in the server's worker; the request answers at once, and the workspace's events tell every
// client of it ("model_switching", then "model"), so another tab's or the scene's switch shows here too.
$("model-select").addEventListener("change", async () => {
  try {
    await api("POST", "/api/models/select?wait=false", { name: $("model-select").value });
  } catch (e) {
    toast(e.message, true);
    loadModels(); // the menu shows the hosted model again
  }
});

export function showSwitching(name) {
  state.switchingTo = name; // the badge says so until the switch is over, whatever refreshes it meanwhile
  $("model-badge").textContent = `model: switching to ${name}…`;
  $("model-select").disabled = true;
  watchReadiness();
}

// Another model is hosted: its card, and no frames of the one before on show as if they were its.
export async function modelSwitched() {
  const before = state.card && state.card.name;
  state.switchingTo = null;
  $("model-select").disabled = false;
  await refreshModel();
  loadModels();
  if (!state.card || state.card.name === before) return;
  forgetNavigation(); // planned and imagined by the model before
  if (state.rollout && state.rollout.model !== state.card.name) clearRollout();
}

// The card appears once the weights are loaded (the readiness says when).
export async function refreshModel() {
  try {
    const card = await api("GET", "/api/models/current");
    $("model-badge").textContent = state.switchingTo
      ? `model: switching to ${state.switchingTo}…`
      : `model: ${card.name}` + (card.trained ? "" : " (untrained)");
    $("warning").hidden = !card.warning;
    $("warning").textContent = card.warning || "";
    state.card = card;
    if (card.drive && !card.drive.live) $("drive-info").textContent = card.drive.note; // before a key says so
    charts.renderCard($("model-card"), card);
    labelModelDefault(card);
  } catch (e) {
    /* still loading: showReadiness fetches it again */
  }
}
