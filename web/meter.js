// The hallucination meter on the page: S samples of each frame and how much they disagree (server/meter.py). The
// "meter" box rolls out with the hosted model's calibrated S; the strips then say each frame's expected PSNR, mark
// the frames it flags, and can lay the spread over the imagined frames. Where there is no truth (a dataset without
// a map, an uploaded image) the server turns it on by itself.
import { $, state } from "./page.js";

const meterSamples = () => (state.card && state.card.meter ? state.card.meter.samples : 4);

// The box follows the samples field (the workspace's setting): on with two or more.
export function showMeterBox() {
  const samples = parseInt($("samples").value, 10) || 1;
  $("meter").checked = samples >= 2;
  const m = state.card && state.card.meter;
  $("meter").parentElement.title =
    `${meterSamples()} samples of every frame (${meterSamples()}x the cost): the spread, an expected error and ` +
    "likely hallucinations where there is no truth. " +
    (m && m.calibrated ? `Calibrated on ${m.calibrated_on}.` : "Not calibrated for this model: the spread alone.");
}

// onChange(): push the knobs (the samples field changed).
export function setUpMeter(onChange) {
  $("meter").addEventListener("change", () => {
    $("samples").value = $("meter").checked ? meterSamples() : 1;
    onChange();
  });
  $("meter-overlay").addEventListener("change", () => state.rollout && showMeter(state.rollout));
}

// A rollout's meter on its strips: expected PSNR per frame, flagged frames, the overlay; its summary as text.
export function showMeter(r) {
  const m = r.meter;
  $("meter-row").hidden = !m;
  $("meter-overlay").parentElement.hidden = !m;
  if (!m) return "";
  const pred = [...$("strip-pred").children];
  const overlay = $("meter-overlay").checked && r.images.overlay;
  pred.forEach((img, i) => {
    img.src = overlay ? r.images.overlay[i] : r.images.pred[i];
  });
  $("strip-meter").replaceChildren(
    ...m.spread.map((s, i) => {
      const cell = document.createElement("span");
      const flagged = m.flagged.includes(i);
      cell.className = "meter-cell" + (flagged ? " flagged" : "");
      cell.textContent = m.expected_psnr ? `${m.expected_psnr[i].toFixed(0)} dB` : s.toFixed(1);
      cell.title =
        `step ${i + 1}: spread ${s.toFixed(2)} (${m.spread_kind}, ${m.samples} samples)` +
        (m.expected_psnr ? ` → expected PSNR ${m.expected_psnr[i].toFixed(1)} dB` : "") +
        (flagged ? " · likely a hallucination (its spread is at the flag's threshold or above)" : "");
      if (flagged && pred[i]) {
        pred[i].classList.add("flagged");
        pred[i].title += " · likely a hallucination (the meter)";
      }
      return cell;
    }),
  );
  if (!m.expected_psnr) return ` · meter: ${m.note}`;
  return (
    ` · meter (${m.samples} samples, calibrated on ${m.calibrated_on}): ` +
    `${m.flagged.length} of ${m.spread.length} frames flagged as likely hallucinations` +
    (m.note ? ` (${m.note})` : "")
  );
}
