// The ranking table: the candidates of a ranking (or of a CEM plan's last population) best first, with their
// energy, final pose and, where the result carries it, the true distance of that pose to the goal.
// A row click selects a candidate; it never rolls it out (the energy bars do that). The selected one is
// highlighted in the table, on the minimap and in the scene's fan, and offered as the drawn path.
import { api } from "./api.js";

const dash = (v, digits) => (v === null || v === undefined ? "–" : v.toFixed(digits));

// Best first. A ranking sends its own order, which also orders the candidates that violate a constraint
// (by how much); a CEM population is sorted here by energy, a violating one (no energy) last.
function candidateOrder(result) {
  if (result.order) return result.order;
  const energy = (i) => result.candidates[i].energy ?? Infinity;
  return result.candidates.map((_, i) => i).sort((a, b) => energy(a) - energy(b) || a - b);
}

function correlationLine(rho) {
  return rho === null || rho === undefined
    ? "energy vs true distance: too few finite energies to correlate"
    : `energy vs true distance: Spearman ${rho.toFixed(2)} (1 = the energy ranks as the truth)`;
}

function candidateRow(candidate, rank, isBest) {
  const [x, y, yaw] = candidate.poses[candidate.poses.length - 1];
  const tr = document.createElement("tr");
  tr.dataset.index = candidate.index;
  tr.classList.toggle("best", isBest);
  tr.classList.toggle("violates", candidate.feasible === false);
  tr.title =
    `candidate #${candidate.index}` +
    (isBest ? " (the best)" : "") +
    (candidate.feasible === false ? ": violates a hard constraint" : "") +
    " — click to highlight it here and in the scene";
  tr.innerHTML =
    `<td>${rank + 1}${isBest ? " ★" : ""}</td><td>#${candidate.index}</td><td>${dash(candidate.energy, 3)}</td>` +
    `<td>${x.toFixed(2)}</td><td>${y.toFixed(2)}</td><td>${((yaw * 180) / Math.PI).toFixed(0)}</td><td>${dash(candidate.goal_error_m, 2)}</td>`;
  return tr;
}

function markSelected(el, index) {
  el.querySelectorAll("tbody tr").forEach((tr) => {
    const on = +tr.dataset.index === index;
    tr.classList.toggle("sel", on);
    tr.setAttribute("aria-selected", on ? "true" : "false");
  });
}

// onSelect(index) is told the candidate a row click selects, for the other views to highlight it.
export function showRankingTable(el, result, onSelect) {
  el.innerHTML =
    `<div class="rank-corr muted">${correlationLine(result.energy_truth_spearman)}</div>` +
    '<div class="rank-scroll"><table><thead><tr><th>rank</th><th>cand.</th><th>energy</th><th>x m</th><th>y m</th>' +
    '<th>yaw °</th><th title="distance of the final pose to the goal (the map\'s truth)">error m</th></tr></thead><tbody></tbody></table></div>';
  const body = el.querySelector("tbody");
  candidateOrder(result).forEach((i, rank) => {
    const tr = candidateRow(result.candidates[i], rank, i === result.best);
    tr.addEventListener("click", () => {
      markSelected(el, i);
      onSelect(i);
    });
    body.appendChild(tr);
  });
  el.hidden = false;
}

// A candidate picked in the table or on the energy bars: the scene rings it as the table does, and the button
// below offers it as the drawn path (rolling a candidate out never replaces that path). say(text) reports.
export function pickCandidate(wid, result, index, say) {
  markSelected(document.getElementById("ranking-table"), index);
  api("PUT", `/api/planning/workspaces/${wid}/selected`, { plan_id: result.id, index }).catch((e) => say(e.message));
  const button = document.getElementById("candidate-path");
  button.hidden = false;
  button.textContent = `Use candidate #${index} as the drawn path`;
  button.onclick = () =>
    api("POST", `/api/planning/workspaces/${wid}/candidate-path`, { plan_id: result.id, index })
      .then(() => say(`candidate #${index} is now the drawn path (Undo or Clear edit it)`))
      .catch((e) => say(e.message));
}

// A result of the map before: its table and its offer go.
export function forgetCandidates() {
  document.getElementById("ranking-table").hidden = true;
  document.getElementById("candidate-path").hidden = true;
}

// The fan on the minimap: each candidate in its energy's colour (the best thicker, a violating one dashed),
// the selected one amber on top. toPx(x, y) -> [px, py] places a world point.
export function drawFan(g, result, selected, toPx) {
  const trace = (poses) => tracePath(g, result.start, poses, toPx);
  result.candidates.forEach((candidate, i) => {
    g.strokeStyle = `rgb(${candidate.colour})`;
    g.lineWidth = i === result.best ? 3 : 1;
    g.setLineDash(candidate.feasible === false ? [3, 3] : []);
    trace(candidate.poses);
  });
  g.setLineDash([]);
  const sel = result.candidates[selected];
  if (!sel) return;
  g.strokeStyle = "#f59e0b";
  g.lineWidth = 4;
  trace(sel.poses);
  const [ex, ey] = toPx(...sel.poses.at(-1));
  g.beginPath();
  g.arc(ex, ey, 5, 0, 7);
  g.stroke();
}

// A path from ``start`` (x, y, ...) through ``poses``, stroked in the context's current style.
export function tracePath(g, start, poses, toPx) {
  g.beginPath();
  [[start[0], start[1]], ...poses].forEach(([x, y], j) => {
    const [px, py] = toPx(x, y);
    if (j) g.lineTo(px, py);
    else g.moveTo(px, py);
  });
  g.stroke();
}

// The line under a result: what it is, what violates, how near its best ends to the goal (where the map tells),
// and, for the page's own request, how long it took from the click.
export function planSummary(result, tookSeconds) {
  const viol = result.candidates.filter((candidate) => !candidate.feasible).length;
  const errors = result.candidates
    .map((candidate) => candidate.goal_error_m)
    .filter((e) => e !== null && e !== undefined);
  const best = result.candidates[result.best].goal_error_m;
  return (
    (result.message || `${result.candidates.length} candidates; best #${result.best}`) +
    (viol ? ` · ${viol} violate a constraint (grey)` : "") +
    (best !== null && best !== undefined
      ? ` · best ends ${best.toFixed(2)} m from the goal (nearest candidate ${Math.min(...errors).toFixed(2)} m)`
      : "") +
    (tookSeconds !== null ? ` · ${tookSeconds.toFixed(1)} s` : "")
  );
}

// While a ranking or plan runs (this page's or another client's on the workspace): no second one, and Cancel.
export function planBusy(on) {
  document.getElementById("rank").disabled = document.getElementById("plan").disabled = on;
  document.getElementById("plan-cancel").disabled = !on;
}
