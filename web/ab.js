// A/B: two checkpoints or two sampler settings on the drawn path, one seed, side-by-side strips and error curves.
import { act } from "./readiness.js";
import { api } from "./api.js";
import * as charts from "./charts.js";
import { truthLabel } from "./datasets.js";
import { FormError, readFields } from "./forms.js";
import { $, fillStrip, state } from "./page.js";

const say = (m) => {
  $("ab-info").textContent = m;
};

// An arm as the API takes it; a FormError when its steps or the shared seed is out of its limits.
function abArm(side) {
  const v = readFields({ steps: $(`ab-${side}-steps`), seed: [$("seed"), { optional: true }] });
  const settings = {
    sampler: $(`ab-${side}-sampler`).value,
    steps: v.steps,
    timestep_spacing: $(`ab-${side}-spacing`).value || null,
    time_skip: parseInt($("time-skip").value, 10),
    block: parseInt($("block").value, 10),
    seed: v.seed,
  };
  return { model: $(`ab-${side}-model`).value || null, settings };
}

$("ab-run").addEventListener("click", async () => {
  try {
    const j = await act("POST", `/api/workspaces/${state.ws}/ab`, { a: abArm("a"), b: abArm("b") }, say);
    state.jobId = j.id;
    say(`A/B queued: position ${j.position}, ETA ${(j.eta_s || 0).toFixed(1)} s…`);
  } catch (e) {
    say(e instanceof FormError ? `Not sent: ${e.message}` : e.message);
  }
});

export async function loadAB(id) {
  const r = await api("GET", `/api/ab/${id}`);
  state.ab = r;
  fillStrip("ab-strip-a", r.a.rollout.images.pred);
  fillStrip("ab-strip-b", r.b.rollout.images.pred);
  fillStrip("ab-strip-truth", r.a.rollout.images.truth);
  $("ab-truth-label").textContent = truthLabel(r.truth);
  const s = r.summary,
    f = (v) => (v === null || v === undefined ? "–" : v.toFixed(2));
  say(
    `A: ${r.a.label} — mean PSNR ${f(s.mean_psnr_a)} dB · B: ${r.b.label} — mean PSNR ${f(s.mean_psnr_b)} dB` +
      (s.closer_to_truth ? ` · closer to the truth: ${s.closer_to_truth.toUpperCase()}` : "") +
      ` · A vs B ${f(s.mean_psnr_a_vs_b)} dB`,
  );
  charts.drawABCurve($("ab-curve"), state.ab);
}
