/* The buttons, the space bar and the go-to confirmation. */
import { applyStatus, redrawCharts } from "./app.js";
import { api, finishLogin } from "./connection.js";
import { $, S, isNum, toast } from "./state.js";
import { renderStatus, setMode } from "./status.js";

// ------------------------------------------------------------------ commands and controls
export async function command(path, body, label) {
  try {
    const seq = S.messages;
    const res = await api("POST", path, body);
    // The answer's mode is news only if the socket has said nothing since: an iteration
    // that arrived meanwhile (a go-to that already ended, say) is newer than the answer.
    const fresh = S.messages === seq || !S.connected;
    if (fresh && res && typeof res === "object" && res.mode) setMode(res.mode);
    if (fresh && res && res.status) applyStatus(res.status);
    toast(label + (res && res.path ? ` → ${res.path}` : ""), "ok");
    renderStatus();
    return res;
  } catch (e) {
    toast(`${label} failed: ${e.message}`, "error");
    return null;
  }
}
// Before a go-to starts, ask the daemon how likely it is to arrive (GET /api/goto/preview);
// at p(reach) 0 the brain knows no way there, so ask the user first.
export async function commandGoto(body, what) {
  let pv = null;
  const q = isNum(body.state) ? `state=${body.state}` : body.posture ? `posture=${encodeURIComponent(body.posture)}` : null;
  if (q) {
    try { pv = await api("GET", `api/goto/preview?${q}`); } catch (_) { pv = null; } // an older daemon: just go
  }
  // With G6 a recorded route (pv.hops, an array) is followed first, whatever P_SA believes.
  if (pv && isNum(pv.p_reach) && pv.p_reach < 0.005 && !Array.isArray(pv.hops)) {
    const from = isNum(pv.from) ? `state ${pv.from}` : "here";
    const ok = await confirmDialog(
      `p(reach) 0% — from ${from}, the brain knows no way to ${what}${pv.target !== body.state ? ` (state ${pv.target})` : ""}`
      + ` within ${pv.max_steps ?? "its"} steps${pv.visited === false ? "; it has never been there" : ""}.`
      + " The go-to will most likely end at the step limit and leave learning paused.");
    if (!ok) { toast(`Go-to ${what} not started`); return null; }
  }
  return command("api/goto", body, `Go-to ${what}`);
}
export function confirmDialog(text) {
  const dlg = $("#confirm");
  $("#confirm-text").textContent = text;
  return new Promise((resolve) => {
    const done = (v) => {
      dlg.removeEventListener("close", onClose);
      if (dlg.open) dlg.close();
      resolve(v);
    };
    const onClose = () => done(dlg.returnValue === "ok");
    $("#confirm-ok").onclick = (ev) => { ev.preventDefault(); done(true); };
    $("#confirm-cancel").onclick = () => done(false);
    dlg.addEventListener("close", onClose);
    dlg.returnValue = "";
    dlg.showModal();
    $("#confirm-cancel").focus();
  });
}

export function wire() {
  $("#btn-pause").addEventListener("click", () => command("api/pause", undefined, "Pause"));
  $("#btn-resume").addEventListener("click", () => command("api/resume", undefined, "Resume"));
  $("#btn-stop").addEventListener("click", () => command("api/stop", undefined, "E-stop"));
  $("#btn-checkpoint").addEventListener("click", () => command("api/checkpoint", undefined, "Checkpoint"));
  $("#btn-goto").addEventListener("click", () => {
    const p = $("#posture").value;
    commandGoto({ posture: p }, p);
  });
  $("#btn-cancel-goto").addEventListener("click", () => command("api/goto", { cancel: true }, "Cancel go-to"));
  $("#speed-set").addEventListener("change", async (ev) => {
    const v = ev.target.value;
    const res = await command("api/speed", { speed: v === "fast" ? "fast" : Number(v) }, `Speed ${v === "fast" ? "fast" : "×" + v}`);
    if (res && res.health) { S.status.robot = { ...(S.status.robot || {}), health: res.health }; }
    ev.target.blur();
  });
  $("#login-form").addEventListener("submit", (ev) => { ev.preventDefault(); finishLogin(true); });
  $("#login-cancel").addEventListener("click", () => finishLogin(false));
  $("#login").addEventListener("cancel", () => finishLogin(false));
  // Space toggles pause/resume, unless the user is typing or operating a control.
  // Space only ever toggles pause: on a focused button it must not press that button again
  // (the browser's default), which could repeat an E-stop, a go-to or a checkpoint.
  const typing = (t) => t && (["INPUT", "SELECT", "TEXTAREA"].includes(t.tagName) || t.closest("dialog"));
  document.addEventListener("keyup", (ev) => {
    if (ev.code === "Space" && !typing(ev.target)) ev.preventDefault();
  });
  document.addEventListener("keydown", (ev) => {
    if (ev.code !== "Space") return;
    const t = ev.target;
    if (typing(t)) return;
    ev.preventDefault();
    if (ev.repeat) return;
    if (!S.connected) { toast("offline: the daemon is not answering"); return; }
    const mode = S.status.mode;
    // Never leave an E-stop or a fault by a stray key press: that takes the Resume button.
    if (mode === "stopped" || mode === "fault") toast(`${mode}: use the Resume button to continue`);
    else if (mode === "paused") command("api/resume", undefined, "Resume");
    else command("api/pause", undefined, "Pause");
  });
  window.addEventListener("resize", redrawCharts);
  if (window.ResizeObserver) new ResizeObserver(redrawCharts).observe($(".layout"));
}
