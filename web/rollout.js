// Rolling out the drawn path: the sampler knobs, the Roll out button, and the film strips, the timeline, the big
// view and the action table that show a rollout; an uploaded image as the context ("unknown environment").
import { act } from "./readiness.js";
import { api } from "./api.js";
import * as charts from "./charts.js";
import { truthLabel } from "./datasets.js";
import { FormError, readFields, showServerErrors } from "./forms.js";
import { setUpMeter, showMeter, showMeterBox } from "./meter.js";
import { $, fillStrip, state, toast } from "./page.js";
import { refreshPath } from "./workspace.js";

// The knobs as the API takes them; a FormError (named beside each wrong field) when one is out of its limits.
export function knobSettings() {
  const v = readFields({ steps: $("steps"), samples: $("samples"), seed: [$("seed"), { optional: true }] });
  return {
    sampler: $("sampler").value,
    steps: v.steps,
    timestep_spacing: $("spacing").value || null,
    time_skip: parseInt($("time-skip").value, 10),
    block: parseInt($("block").value, 10),
    samples: v.samples,
    seed: v.seed,
  };
}

// Send the knobs unless the server has them from this page already (then show their cost); false, saying why, if wrong.
export async function pushSettings(say = toast) {
  let settings;
  try {
    settings = knobSettings();
  } catch (e) {
    if (!(e instanceof FormError)) throw e;
    say(`Not sent: ${e.message}`, true);
    return false;
  }
  forgetNotSent(); // every knob reads right now
  const sent = JSON.stringify(settings);
  if (sent === state.pushed) return true;
  try {
    state.wsState = await api("PATCH", `/api/workspaces/${state.ws}`, { settings });
    state.pushed = sent;
    await refreshPath();
    return true;
  } catch (e) {
    showServerErrors(e);
    say(e.message, true);
    return false;
  }
}
// A "Not sent: <field> ..." line stops being true once the knobs are sent.
function forgetNotSent() {
  ["rollout-info", "plan-info", "ds-info", "ab-info"].forEach((id) => {
    if ($(id).textContent.startsWith("Not sent: ")) $(id).textContent = "";
  });
}

["sampler", "steps", "spacing", "time-skip", "block", "samples", "seed"].forEach((id) =>
  $(id).addEventListener("change", () => pushSettings()),
);
$("samples").addEventListener("change", showMeterBox);
setUpMeter(() => pushSettings());

$("rollout").addEventListener("click", async () => {
  try {
    if (!(await pushSettings())) return;
    const j = await act("POST", `/api/workspaces/${state.ws}/rollout`, undefined, toast);
    state.jobId = j.id;
    $("job-info").textContent =
      j.status === "done" ? (j.cached ? "cached" : "done") : `position ${j.position}, ETA ${j.eta_s.toFixed(1)} s`;
  } catch (e) {
    toast(e.message, true);
  }
});
$("cancel").addEventListener("click", async () => {
  if (state.jobId) await api("DELETE", `/api/jobs/${state.jobId}`).catch(() => {});
});

const showFrame = (i) => api("POST", `/api/workspaces/${state.ws}/frame`, { frame: i }).catch(() => {});

const fillFrames = (id, urls) => fillStrip(id, urls, showFrame); // a click on a frame scrubs to it

// Where the truth is the nearest recorded frame, how far from the imagined pose it was recorded.
function showTruthDistances(r) {
  const far = r.truth && r.truth.kind === "nearest_recorded" ? r.truth.distance || [] : [];
  far.forEach((d, i) => {
    const img = $("strip-truth").children[i];
    if (img) img.title = `step ${i + 1}: the nearest recorded frame, ${d.toFixed(2)} m (pose distance) away`;
  });
  if (!far.length) return;
  const median = [...far].sort((a, b) => a - b)[far.length >> 1];
  $("strip-info").textContent +=
    ` · truth up to ${Math.max(...far).toFixed(2)} m from the imagined pose (median ${median.toFixed(2)} m):` +
    " the further, the less it says";
}

// Frames whose truth left the drawn path (a wall stopped the robot) or has no recorded frame near it (a dataset with
// no map), marked in the strips: the page's own words for the rollout's warning.
function markStripFlags(r) {
  const mark = (strip, indices, cls, why) =>
    (indices || []).forEach((i) => {
      const img = $(strip).children[i];
      if (!img) return;
      img.classList.add(cls);
      img.title += ` · ${why}`;
    });
  const walls = (r.truth && r.truth.walls) || [];
  const off = (r.truth && r.truth.off_support) || [];
  mark("strip-pred", walls, "bumped", "the robot bumped a wall here: its truth stands where the wall stopped it");
  mark("strip-truth", walls, "bumped", "where the wall stopped the robot");
  mark("strip-truth", off, "off-support", "no frame recorded near this pose: the nearest one, far off");
  const said = [];
  if (walls.length) said.push(`red: bumped a wall at ${walls.length}`);
  if (off.length) said.push(`amber dashes: off the recorded poses at ${off.length}`);
  if (said.length) $("strip-info").textContent += ` · ${said.join(", ")} of ${r.n_predictions} frames`;
}

function fillActionTable(r) {
  const tb = $("actions").querySelector("tbody");
  tb.innerHTML = "";
  const num = (v, digits) => (v === undefined ? "–" : v.toFixed(digits));
  r.actions.forEach((a, i) => {
    const tr = document.createElement("tr");
    tr.dataset.i = i;
    tr.innerHTML =
      `<td>${i + 1}</td><td>${a.metric[0].toFixed(2)}</td><td>${a.metric[1].toFixed(2)}</td><td>${a.dyaw_deg.toFixed(0)}</td>` +
      `<td>(${a.action.map((v) => v.toFixed(2)).join(", ")})</td>` +
      `<td>${num(r.metrics.psnr[i], 1)}</td><td>${num(r.metrics.ssim[i], 2)}</td>`;
    tb.appendChild(tr);
  });
}

export async function loadRollout(id, frame) {
  const r = await api("GET", `/api/rollouts/${id}?inline=true`); // every frame in this one response
  state.rollout = r;
  $("truth-label").textContent = truthLabel(r.truth);
  fillFrames("strip-pred", r.images.pred);
  fillFrames("strip-truth", r.images.truth);
  fillFrames("strip-diff", r.images.diff);
  fillFrames("strip-context", r.images.context);
  fillFrames("strip-spread", r.images.spread);
  $("spread-row").hidden = !r.images.spread;
  const s = r.settings;
  $("strip-info").textContent =
    `${r.model} · ${r.id} · seed ${r.seed} · ${s.sampler}${s.steps} ${s.timestep_spacing} · skip ${r.time_skip}` +
    (s.block > 1 ? ` · ${s.block} per hop` : "");
  showTruthDistances(r);
  markStripFlags(r);
  $("strip-info").textContent += showMeter(r);
  $("timeline").max = Math.max(r.n_predictions - 1, 0);
  $("timeline").disabled = false;
  const ms = Math.round(r.timing.request_to_last_frame_ms || r.timing.compute_ms);
  toast(
    `${r.n_predictions} predictions, seed ${r.seed}: ${ms} ms server-side` + (r.warning ? ` — ${r.warning}` : ""),
    false,
  );
  if (r.warning && !r.images.truth) {
    $("upload-info").hidden = false;
    $("upload-info").textContent = r.warning;
  }
  fillActionTable(r);
  selectFrame(frame || 0, false);
}

// No rollout on show: the strips, the big view, the action table and the error curve empty.
export function clearRollout() {
  state.rollout = null;
  ["strip-pred", "strip-truth", "strip-diff", "strip-spread", "strip-context", "strip-meter"].forEach((id) =>
    fillFrames(id, []),
  );
  $("meter-row").hidden = true;
  ["big-pred", "big-truth", "big-diff"].forEach((id) => $(id).removeAttribute("src"));
  $("actions").querySelector("tbody").innerHTML = "";
  $("strip-info").textContent = "";
  $("frame-label").textContent = "–";
  $("timeline").disabled = true;
  const curve = $("error-curve");
  curve.getContext("2d").clearRect(0, 0, curve.width, curve.height);
}

export function selectFrame(i, push) {
  const r = state.rollout;
  if (!r) return;
  i = Math.max(0, Math.min(i, r.n_predictions - 1));
  state.frame = i;
  $("timeline").value = i;
  $("frame-label").textContent = `${i + 1}/${r.n_predictions}`;
  document.querySelectorAll(".strip img").forEach((img) => {
    img.classList.toggle("sel", +img.dataset.i === i && img.parentElement.id !== "strip-context");
  });
  document.querySelectorAll(".strip img.sel").forEach(centreInStrip);
  document.querySelectorAll("#actions tbody tr").forEach((tr) => tr.classList.toggle("sel", +tr.dataset.i === i));
  $("big-pred").src = r.images.pred[i];
  $("big-truth").src = r.images.truth ? r.images.truth[i] : "";
  $("big-diff").src = r.images.diff ? r.images.diff[i] : "";
  charts.drawErrorCurve($("error-curve"), state.rollout, state.frame);
  if (push) showFrame(i);
}
$("timeline").addEventListener("input", () => selectFrame(parseInt($("timeline").value, 10), true));

// The strip follows the timeline: its selected frame scrolled to the middle.
function centreInStrip(img) {
  const strip = img.parentElement,
    a = img.getBoundingClientRect(),
    b = strip.getBoundingClientRect();
  strip.scrollLeft += a.left + a.width / 2 - (b.left + strip.clientWidth / 2);
}

// ------------------------------------------------------------------------------------- unknown environment
$("upload").addEventListener("change", async () => {
  const f = $("upload").files[0];
  if (!f) return;
  $("upload-info").hidden = false;
  try {
    const r = await api("POST", "/api/uploads", f, { raw: true });
    await api("PATCH", `/api/workspaces/${state.ws}`, { upload_id: r.upload_id, use_upload: true });
    $("use-upload").disabled = false;
    $("use-upload").checked = true;
    $("upload-info").textContent = "⚠ " + r.warning;
  } catch (e) {
    $("upload-info").textContent = e.message;
  }
});
$("use-upload").addEventListener("change", () =>
  api("PATCH", `/api/workspaces/${state.ws}`, { use_upload: $("use-upload").checked }).catch(() => {}),
);
