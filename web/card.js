// The model card a person reads (GET /api/models/current, server/card.py): what the model is, its lineage, its
// headline figures with their intervals and baselines, what it cannot do, the records they came from, and the raw
// record (metrics.json as shipped, and the config) behind a collapsed disclosure.

const esc = (v) =>
  String(v ?? "").replace(/[<>&"]/g, (c) => ({ "<": "&lt;", ">": "&gt;", "&": "&amp;", '"': "&quot;" })[c]);

const section = (id, title, body) => `<section class="card-${id}"><h3>${esc(title)}</h3>${body}</section>`;
const note = (text) => `<p class="muted">${esc(text)}</p>`;

// Stages (and notes) the manifest does not record come from the checkpoint's card.yaml, its words from
// docs/model.md: marked *, their source said once under the list.
function lineage(card) {
  const steps = card.lineage || [];
  if (!steps.length) return note(card.lineage_note || "No lineage recorded.");
  const fromFile = steps
    .map((s) => (s.source.startsWith("manifest") ? s.source.split("; note: ")[1] : s.source))
    .filter(Boolean);
  const items = steps
    .map(
      (s) =>
        `<li title="${esc(s.source)}"><span class="steps">${esc(s.steps)}</span> ` +
        `<b>${esc(s.stage)}</b>: ${esc(s.what)}` +
        (s.source.startsWith("manifest") ? "" : " *") +
        (s.note ? ` <span class="muted">(${esc(s.note)} *)</span>` : "") +
        `</li>`,
    )
    .join("");
  const foot = fromFile.length
    ? `<div class="muted small">* from ${esc([...new Set(fromFile)].join(", "))}; the rest from the manifest</div>`
    : "";
  return `<ol>${items}</ol>${foot}`;
}

function headline(card) {
  const figs = card.headline || [];
  if (!figs.length) return note(card.headline_note || "No figures recorded.");
  return `<ul>${figs
    .map(
      (f) =>
        `<li title="${esc(f.source)}"><b>${esc(f.name)}</b> ` +
        `<span class="verdict ${esc(f.verdict.replace(" ", "-"))}">${esc(f.verdict)}</span>` +
        `<div class="said">${esc(f.said)}</div></li>`,
    )
    .join("")}</ul>`;
}

function limits(card) {
  return `<ul>${(card.limits || []).map((l) => `<li title="${esc(l.source)}">${esc(l.text)}</li>`).join("")}</ul>`;
}

function records(card) {
  const rows = card.records || [];
  if (!rows.length) return "";
  return `<div class="card-records muted">From: ${rows
    .map((r) => `<code>${esc(r.path)}</code>` + (r.used ? "" : ` (not used: ${esc(r.why || "unreadable")})`))
    .join(", ")}</div>`;
}

function raw(card) {
  const keys = (o) => (o && typeof o === "object" ? Object.keys(o).length : 0);
  const what = card.metrics
    ? `metrics.json as shipped (${keys(card.metrics)} top-level keys) and the config`
    : "the config (no metrics.json)";
  const speed = card.forward_ms_batch1 !== undefined ? `, ${card.forward_ms_batch1} ms per forward at batch 1` : "";
  let body = "";
  if (card.metrics) body += `<h4>metrics</h4><pre>${esc(JSON.stringify(card.metrics, null, 1))}</pre>`;
  body += `<h4>config</h4><pre>${esc(JSON.stringify(card.config || {}, null, 1))}</pre>`;
  return `<details class="card-raw"><summary>The raw record: ${esc(what)}${esc(speed)}</summary>${body}</details>`;
}

export function renderCard(el, card) {
  const kind = card.source + (card.trained || card.source === "untrained" ? "" : ", untrained");
  const head =
    (card.warning ? `<div class="warn">${esc(card.warning)}</div>` : "") +
    `<p class="card-summary"><b>${esc(card.name)}</b> <span class="muted">(${esc(kind)})</span> ` +
    `${esc(card.summary || "")}</p>`;
  el.innerHTML =
    head +
    section("lineage", "Lineage", lineage(card)) +
    section("headline", "Headline figures", headline(card)) +
    section("limits", "What it cannot do", limits(card)) +
    records(card) +
    raw(card);
  el.className = "";
}
