// Live drive: a held key (I J K L U O) steps the model on from where the drive stands for as long as it is held, a
// button click one step; it answers at once, so it waits for the model to be ready rather than queueing.
import { api } from "./api.js";
import { FormError } from "./forms.js";
import { state } from "./page.js";

const $ = (id) => document.getElementById(id);
// What the server says a step costs (the card's at its default steps, a drive start's at its own): a model too slow
// to drive live (an official size on a CPU) says so, and a held key then sends one step at a time.
let estimate = null;
const cardName = () => state.card && state.card.name;
const current = () => (estimate && estimate.model === cardName() ? estimate : state.card && state.card.drive);
const live = () => !current() || current().live;

// ws(): the workspace id; knobSettings(): the sampler settings (a FormError when a field is wrong);
// ready(): the model host's readiness (GET /api/ready); moved(pose): told where each step stands (null: reset).
export function setUpDrive(ws, knobSettings, ready, moved) {
  ["d-dx", "d-dy", "d-dyaw", "d-k"].forEach((id) =>
    $(id).addEventListener("input", () => {
      $(id + "-v").textContent = $(id).value;
    }),
  );
  // A press is one step. Once the key's auto-repeat shows it held, it drives on at the world's speed: one step per
  // time shift of world time (k frames at 4 Hz), whatever the key repeats at, with up to IN_FLIGHT steps on their
  // way (the server runs them in order) so a round trip never holds the next one back. A key counts as held until
  // its keyup, or HOLD_MS after its last keydown.
  const IN_FLIGHT = 2,
    HOLD_MS = 600,
    FRAME_MS = 250;
  let heldKey = null,
    heldUntil = 0,
    inFlight = 0,
    sent = 0,
    shown = 0,
    nextAt = 0,
    timer = null;
  function send(key) {
    inFlight++;
    nextAt = performance.now() + FRAME_MS * parseInt($("d-k").value, 10);
    step(key).finally(() => {
      inFlight--;
      pump();
    });
  }
  function pump() {
    const now = performance.now();
    if (heldKey && now >= heldUntil) heldKey = null; // no keyup came: the hold has lapsed
    if (!heldKey || inFlight >= IN_FLIGHT) return;
    if (now >= nextAt) send(heldKey);
    else if (!timer) timer = setTimeout(() => ((timer = null), pump()), nextAt - now);
  }
  function press(key, repeat) {
    if (!isReady()) return;
    if (!live()) {
      // each press waits for its frame
      if (inFlight === 0) send(key);
      else $("drive-info").textContent = `${current().note} (a step is on its way)`;
      return;
    }
    if (!repeat) {
      heldKey = null;
      if (inFlight < IN_FLIGHT) send(key);
    } // a press: one step, not yet a hold
    else {
      heldKey = key;
      heldUntil = performance.now() + HOLD_MS;
      pump();
    }
  }
  function isReady() {
    const r0 = ready();
    if (!(r0 && r0.ready)) $("drive-info").textContent = `Not yet: ${r0 ? r0.message : "the model is starting"}`;
    return Boolean(r0 && r0.ready);
  }
  async function step(key) {
    const seq = ++sent;
    const dx = parseFloat($("d-dx").value),
      dy = parseFloat($("d-dy").value),
      dyaw = parseFloat($("d-dyaw").value);
    const m = {
      i: [dx, 0, 0],
      k: [-Math.abs(dx), 0, 0],
      j: [0, 0, Math.abs(dyaw)],
      l: [0, 0, -Math.abs(dyaw)],
      u: [0, Math.abs(dy), 0],
      o: [0, -Math.abs(dy), 0],
    }[key];
    const t0 = performance.now();
    try {
      const r = await api("POST", "/api/drive/step", {
        workspace: ws(),
        dx: m[0],
        dy: m[1],
        dyaw_deg: m[2],
        time_shift: parseInt($("d-k").value, 10),
      });
      if (seq < shown) return; // an answer overtaken by a later one
      shown = seq;
      moved(r.pose);
      $("drive-pred").src = "data:image/png;base64," + r.frame_png;
      if (r.truth_png) $("drive-truth").src = "data:image/png;base64," + r.truth_png;
      const rtt = performance.now() - t0;
      $("drive-info").innerHTML =
        `t=${r.t} · action (dx ${r.metric[0].toFixed(2)} m, dy ${r.metric[1].toFixed(2)} m, dyaw ${((r.metric[2] * 180) / Math.PI).toFixed(0)}°) → model (${r.action.map((v) => v.toFixed(2)).join(", ")})<br>` +
        `latency: server ${r.latency_ms.toFixed(0)} ms (model ${r.compute_ms.toFixed(0)} ms), round trip ${rtt.toFixed(0)} ms` +
        ` · ${r.seconds.toFixed(2)} s of world time` +
        (r.capped ? ` · move cut to ${r.max_move_m.toFixed(2)} m (the world's speed)` : "") +
        (r.collided ? " · <b>bumped a wall</b>" : "") +
        ` · ${r.collisions} collision${r.collisions === 1 ? "" : "s"}` +
        (r.metrics.psnr !== undefined ? ` · PSNR ${r.metrics.psnr.toFixed(1)} dB` : "") +
        (r.off_support
          ? ` · <b>off the recorded poses</b>: the truth is the nearest recorded frame, ${r.metrics.truth_distance.toFixed(2)} m away`
          : "");
    } catch (e) {
      $("drive-info").textContent = e.message;
      heldKey = null;
    }
  }
  const driveKey = (ev) => {
    const k = ev.key.toLowerCase();
    return k.length === 1 && "ijklou".includes(k) ? k : null;
  };
  document.addEventListener("keydown", (ev) => {
    if (ev.target && ["INPUT", "SELECT", "TEXTAREA"].includes(ev.target.tagName)) return;
    const k = driveKey(ev);
    if (k) {
      ev.preventDefault();
      press(k, ev.repeat);
    }
  });
  document.addEventListener("keyup", (ev) => {
    if (driveKey(ev) === heldKey) heldKey = null;
  });
  // A button click is one step, sent when none is on its way.
  document.querySelectorAll(".drive-keys button[data-key]").forEach((b) =>
    b.addEventListener("click", () => {
      if (inFlight === 0 && isReady()) send(b.dataset.key);
    }),
  );
  $("drive-reset").addEventListener("click", async () => {
    try {
      const started = await api("POST", "/api/drive/start", { workspace: ws(), settings: knobSettings() });
      estimate = { ...started, model: cardName() };
      shown = sent; // an answer still on its way belongs to the drive before the reset
      moved(null);
      ["drive-pred", "drive-truth"].forEach((id) => $(id).removeAttribute("src"));
      $("drive-info").textContent = estimate.live
        ? "reset at the start pose: press a key to drive"
        : `reset at the start pose. ${estimate.note}`;
    } catch (e) {
      $("drive-info").textContent = e instanceof FormError ? `Not sent: ${e.message}` : e.message;
    }
  });
}
