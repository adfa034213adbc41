// Live drive: a key (I J K L U O) or a button is one step of the model from where the drive stands; it answers
// at once, so it waits for the model to be ready rather than queueing.
import { api } from "./api.js";
import { FormError } from "./forms.js";

const $ = (id) => document.getElementById(id);

// ws(): the workspace id; knobSettings(): the sampler settings (a FormError when a field is wrong);
// ready(): the model host's readiness (GET /api/ready).
export function setUpDrive(ws, knobSettings, ready) {
  ["d-dx", "d-dy", "d-dyaw", "d-k"].forEach((id) => $(id).addEventListener("input", () => { $(id + "-v").textContent = $(id).value; }));
  let driving = false;
  async function drive(key) {
    const r0 = ready();
    if (!(r0 && r0.ready)) { $("drive-info").textContent = `Not yet: ${r0 ? r0.message : "the model is starting"}`; return; }
    if (driving) return; driving = true;
    const dx = parseFloat($("d-dx").value), dy = parseFloat($("d-dy").value), dyaw = parseFloat($("d-dyaw").value);
    const m = { i: [dx, 0, 0], k: [-Math.abs(dx), 0, 0], j: [0, 0, Math.abs(dyaw)], l: [0, 0, -Math.abs(dyaw)], u: [0, Math.abs(dy), 0], o: [0, -Math.abs(dy), 0] }[key];
    const t0 = performance.now();
    try {
      const r = await api("POST", "/api/drive/step", { workspace: ws(), dx: m[0], dy: m[1], dyaw_deg: m[2], time_shift: parseInt($("d-k").value, 10) });
      $("drive-pred").src = "data:image/png;base64," + r.frame_png;
      if (r.truth_png) $("drive-truth").src = "data:image/png;base64," + r.truth_png;
      const rtt = performance.now() - t0;
      $("drive-info").innerHTML = `t=${r.t} · action (dx ${r.metric[0].toFixed(2)} m, dy ${r.metric[1].toFixed(2)} m, dyaw ${(r.metric[2] * 180 / Math.PI).toFixed(0)}°) → model (${r.action.map((v) => v.toFixed(2)).join(", ")})<br>` +
        `latency: server ${r.latency_ms.toFixed(0)} ms (model ${r.compute_ms.toFixed(0)} ms), round trip ${rtt.toFixed(0)} ms` + (r.metrics.psnr !== undefined ? ` · PSNR ${r.metrics.psnr.toFixed(1)} dB` : "");
    } catch (e) { $("drive-info").textContent = e.message; }
    driving = false;
  }
  document.addEventListener("keydown", (ev) => {
    if (ev.target && ["INPUT", "SELECT", "TEXTAREA"].includes(ev.target.tagName)) return;
    const k = ev.key.toLowerCase(); if ("ijklou".includes(k) && k.length === 1) { ev.preventDefault(); drive(k); }
  });
  document.querySelectorAll(".drive-keys button[data-key]").forEach((b) => b.addEventListener("click", () => drive(b.dataset.key)));
  $("drive-reset").addEventListener("click", async () => {
    try { await api("POST", "/api/drive/start", { workspace: ws(), settings: knobSettings() }); $("drive-info").textContent = "reset at the start pose"; }
    catch (e) { $("drive-info").textContent = e instanceof FormError ? `Not sent: ${e.message}` : e.message; }
  });
}
