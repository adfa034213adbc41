// The page's drawings, from the data they show: the hallucination meter, the energy bars of a ranking or a
// plan, the A/B error curves; the model card is web/card.js (re-exported here).
// A chart drawn at the size it is shown (its CSS size), so that a wide window widens its plot rather than stretching
// its pixels and its text; while hidden it keeps the size it had.
function fitted(c) {
  const w = Math.round(c.clientWidth),
    h = Math.round(c.clientHeight);
  if (w > 0 && h > 0 && (c.width !== w || c.height !== h)) Object.assign(c, { width: w, height: h });
  return c.getContext("2d");
}

export function drawErrorCurve(c, r, frame) {
  const g = fitted(c),
    W = c.width,
    H = c.height,
    pad = 28;
  g.clearRect(0, 0, W, H);
  g.font = "10px sans-serif";
  if (!r) return;
  const ps = r.metrics.psnr || [],
    ss = r.metrics.ssim || [],
    sp = r.metrics.spread || [],
    expected = (r.meter && r.meter.expected_psnr) || []; // the meter's word where there may be no truth
  if (!ps.length && !expected.length) {
    g.fillStyle = "#6b7280";
    g.fillText("no truth for this rollout (unknown environment): the hallucination meter needs samples ≥ 2", 10, 20);
    return;
  }
  const n = Math.max(ps.length, expected.length),
    x = (i) => pad + (n === 1 ? 0 : (i * (W - pad - 10)) / (n - 1));
  const yP = (v) => H - pad - (Math.min(Math.max(v, 0), 40) / 40) * (H - pad - 10);
  const yS = (v) => H - pad - Math.min(Math.max(v, 0), 1) * (H - pad - 10);
  g.strokeStyle = "#ddd";
  g.strokeRect(pad, 10, W - pad - 10, H - pad - 10);
  g.fillStyle = "#444";
  g.fillText("40 dB", 0, 14);
  g.fillText("0", 16, H - pad);
  g.fillText("step →", W - 45, H - 8);
  const line = (vals, y, col) => {
    g.strokeStyle = col;
    g.fillStyle = col;
    g.lineWidth = 2;
    g.beginPath();
    vals.forEach((v, i) => (i ? g.lineTo(x(i), y(v)) : g.moveTo(x(i), y(v))));
    g.stroke();
    vals.forEach((v, i) => {
      g.beginPath();
      g.arc(x(i), y(v), 2.5, 0, 7);
      g.fill();
    });
  };
  line(ps, yP, "#dc2626");
  line(ss, yS, "#2563eb");
  if (expected.length) {
    g.setLineDash([5, 4]);
    line(expected, yP, "#b45309");
    g.setLineDash([]);
    g.fillStyle = "#9333ea";
    (r.meter.flagged || []).forEach((i) => g.fillRect(x(i) - 4, 11, 8, 8)); // likely hallucinations, on top
  }
  if (sp.length)
    line(
      sp.map((v) => v / 64),
      yS,
      "#9333ea",
    );
  g.strokeStyle = "#f59e0b";
  g.lineWidth = 1;
  g.beginPath();
  g.moveTo(x(frame), 10);
  g.lineTo(x(frame), H - pad);
  g.stroke();
  g.fillStyle = "#dc2626";
  g.fillText("PSNR (0–40 dB)", pad + 4, H - 12);
  g.fillStyle = "#2563eb";
  g.fillText("SSIM (0–1)", pad + 100, H - 12);
  if (sp.length) {
    g.fillStyle = "#9333ea";
    g.fillText("sample spread", pad + 170, H - 12);
  }
  if (expected.length) {
    g.fillStyle = "#b45309";
    g.fillText("- - expected PSNR (meter); ■ flagged", pad + 250, H - 12);
  }
}

export function drawEnergyBars(c, r) {
  const g = fitted(c),
    W = c.width,
    H = c.height;
  g.clearRect(0, 0, W, H);
  if (!r) return;
  const es = r.candidates.map((k) => k.energy),
    fin = es.filter((e) => e !== null && isFinite(e));
  const lo = Math.min(...fin),
    hi = Math.max(...fin),
    n = es.length,
    bw = (W - 20) / n;
  const order = es.map((e, i) => i).sort((a, b) => (es[a] ?? 1e30) - (es[b] ?? 1e30));
  order.forEach((i, rank) => {
    const e = es[i],
      h = e === null || !isFinite(e) ? H - 20 : 10 + (hi <= lo ? 0 : (e - lo) / (hi - lo)) * (H - 40);
    g.fillStyle = `rgb(${r.candidates[i].colour})`;
    g.fillRect(10 + rank * bw, H - 10 - h, Math.max(bw - 2, 1), h);
    if (i === r.best) {
      g.strokeStyle = "#000";
      g.lineWidth = 2;
      g.strokeRect(10 + rank * bw, H - 10 - h, Math.max(bw - 2, 1), h);
    }
  });
  g.fillStyle = "#333";
  g.font = "10px sans-serif";
  g.fillText(`energy (sorted; grey = violates a hard constraint)  lo ${lo.toFixed(3)} hi ${hi.toFixed(3)}`, 10, 10);
}

export function drawABCurve(c, r) {
  const g = fitted(c),
    W = c.width,
    H = c.height,
    pad = 28;
  g.clearRect(0, 0, W, H);
  if (!r) return;
  const cv = r.curves;
  const n = Math.max(cv.psnr_a.length, cv.psnr_b.length, cv.psnr_a_vs_b.length, 1);
  const x = (i) => pad + (n === 1 ? 0 : (i * (W - pad - 10)) / (n - 1)),
    y = (v) => H - pad - (Math.min(Math.max(v, 0), 40) / 40) * (H - pad - 10);
  g.strokeStyle = "#ddd";
  g.strokeRect(pad, 10, W - pad - 10, H - pad - 10);
  g.font = "10px sans-serif";
  g.fillStyle = "#444";
  g.fillText("40 dB", 0, 14);
  g.fillText("0", 16, H - pad);
  g.fillText("step →", W - 45, H - 8);
  const line = (vals, col, dash) => {
    if (!vals.length) return;
    g.strokeStyle = col;
    g.fillStyle = col;
    g.lineWidth = 2;
    g.setLineDash(dash || []);
    g.beginPath();
    vals.forEach((v, i) => (i ? g.lineTo(x(i), y(v)) : g.moveTo(x(i), y(v))));
    g.stroke();
    g.setLineDash([]);
    vals.forEach((v, i) => {
      g.beginPath();
      g.arc(x(i), y(v), 2.5, 0, 7);
      g.fill();
    });
  };
  line(cv.psnr_a, "#dc2626");
  line(cv.psnr_b, "#2563eb");
  line(cv.psnr_a_vs_b, "#6b7280", [4, 3]);
  g.fillStyle = "#dc2626";
  g.fillText("A vs truth (PSNR)", pad + 4, H - 12);
  g.fillStyle = "#2563eb";
  g.fillText("B vs truth", pad + 110, H - 12);
  g.fillStyle = "#6b7280";
  g.fillText("A vs B (dashed)", pad + 180, H - 12);
}

export function esc(v) {
  return String(v).replace(/[<>&"]/g, (c) => ({ "<": "&lt;", ">": "&gt;", "&": "&amp;", '"': "&quot;" })[c]);
}
// The model card: what the model is, its lineage, headline figures, limits, then the raw record (web/card.js).
export { renderCard } from "./card.js";
