// The hosted model: the checkpoint switcher, the badge and the model card.
import { api } from "./api.js";
import * as charts from "./charts.js";
import { $, state, toast } from "./page.js";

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

$("model-select").addEventListener("change", async () => {
  $("model-badge").textContent = "model: loading…";
  try {
    await api("POST", "/api/models/select", { name: $("model-select").value });
  } catch (e) {
    toast(e.message, true);
  }
  await refreshModel();
});

// The card appears once the weights are loaded (the readiness says when).
export async function refreshModel() {
  try {
    const card = await api("GET", "/api/models/current");
    $("model-badge").textContent = `model: ${card.name}` + (card.trained ? "" : " (untrained)");
    $("warning").hidden = !card.warning;
    $("warning").textContent = card.warning || "";
    state.card = card;
    charts.renderCard($("model-card"), card);
    labelModelDefault(card);
  } catch (e) {
    /* still loading: showReadiness fetches it again */
  }
}
