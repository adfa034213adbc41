// Export a rollout (GIF, mp4) and save it as a session that replays exactly; the saved sessions' list.
import { api } from "./api.js";
import { $, state, toast } from "./page.js";

const say = (html) => {
  $("export-info").innerHTML = html;
};

async function exportAs(fmt) {
  if (!state.rollout) return say("roll out a path first");
  try {
    const r = await api("POST", "/api/export", { rollout_id: state.rollout.id, format: fmt });
    say(`<a href="${r.url}" download>${r.name}</a> (${(r.bytes / 1024).toFixed(0)} KiB)`);
    const shown = fmt === "mp4" ? $("export-video") : $("export-gif-img");
    shown.src = r.url;
    shown.hidden = false;
  } catch (e) {
    $("export-info").textContent = e.message;
  }
}
$("export-gif").addEventListener("click", () => exportAs("gif"));
$("export-mp4").addEventListener("click", () => exportAs("mp4"));

$("save-session").addEventListener("click", async () => {
  if (!state.rollout) return say("roll out a path first");
  try {
    const body = { rollout_id: state.rollout.id, name: `session ${new Date().toLocaleString()}`, frame: state.frame };
    const r = await api("POST", `/api/sessions?workspace=${state.ws}`, body);
    say(`saved <a href="${r.url}">${r.id}</a> — opens at frame ${state.frame + 1}`);
    refreshSessions();
  } catch (e) {
    $("export-info").textContent = e.message;
  }
});

export async function refreshSessions() {
  try {
    const r = await api("GET", "/api/sessions");
    const ul = $("sessions");
    ul.innerHTML = "";
    r.sessions.slice(0, 20).forEach((s) => {
      const li = document.createElement("li");
      li.innerHTML = `<a href="/?session=${s.id}&frame=${s.frame}">${s.id}</a> ${s.name.replace(/[<>&]/g, "")} · ${s.steps} steps · seed ${s.seed}`;
      ul.appendChild(li);
    });
  } catch (e) {
    /* the list keeps what it showed */
  }
}

// A session named in the page's URL opens in this workspace, at its frame once its rollout arrives.
export async function openSessionFromUrl() {
  const params = new URLSearchParams(location.search);
  const id = params.get("session");
  if (!id) return;
  try {
    state.pendingFrame = parseInt(params.get("frame") || "0", 10);
    await api("POST", `/api/sessions/${encodeURIComponent(id)}/replay?workspace=${state.ws}`);
    toast(`Opening session ${id}…`);
  } catch (e) {
    toast(e.message, true);
  }
}
