/* Talking to the daemon: REST with the bearer token, the websocket with its reconnects and
 * the metrics catch-up. The token is stored only once the daemon has accepted it. */
import { addMetrics, handleMessage, lastMetricIteration, redrawCharts } from "./app.js";
import { $, S, TOKEN_KEY, isNum, toast } from "./state.js";
import { refreshSide, reloadViser, renderOffline, renderStatus } from "./status.js";

// ------------------------------------------------------------------ REST + auth
// The token is only ever *stored* once the daemon has accepted it (a command answered 2xx,
// or a socket opened with it said hello). A token from the link or the dialog is a
// candidate until then; a refused one is dropped, so a reload never brings it back.
export function readToken() {
  const url = new URL(location.href);
  const fromUrl = url.searchParams.get("token");
  if (fromUrl) {
    // Strip it so it does not linger in the address bar, history or screenshots.
    url.searchParams.delete("token");
    history.replaceState(null, "", url.pathname + (url.search || "") + url.hash);
  }
  S.token = fromUrl || sessionStorage.getItem(TOKEN_KEY);
  S.tokenConfirmed = !fromUrl && !!S.token;
}
export function confirmToken(tok) {
  if (!tok || tok !== S.token) return;
  S.tokenConfirmed = true;
  sessionStorage.setItem(TOKEN_KEY, tok);
}
export function dropToken() {
  S.token = null;
  S.tokenConfirmed = false;
  sessionStorage.removeItem(TOKEN_KEY);
}

let loginWaiters = [];
export function loginOpen() { return $("#login").open; }
export function askToken(reason) {
  const dlg = $("#login");
  const err = $("#login-error");
  err.textContent = reason || "";
  err.hidden = !reason;
  if (!dlg.open) {
    // Opened fresh: whatever was refused stays there, selected, so typing replaces it.
    dlg.showModal();
    $("#token-input").select();
  }
  $("#token-input").focus();
  return new Promise((resolve) => loginWaiters.push(resolve));
}
export function finishLogin(ok) {
  const dlg = $("#login");
  if (ok) {
    S.token = $("#token-input").value.trim();
    S.tokenConfirmed = false; // stored once the daemon accepts it
  }
  if (dlg.open) dlg.close();
  const w = loginWaiters;
  loginWaiters = [];
  w.forEach((r) => r(ok));
  if (!ws && reconnectPending) reconnectSoon(); // retries wait while the dialog is up
}

export async function api(method, path, body) {
  const headers = { Accept: "application/json" };
  if (body !== undefined) headers["Content-Type"] = "application/json";
  const tok = S.token;
  if (tok) headers.Authorization = `Bearer ${tok}`;
  const r = await fetch(path, { method, headers, body: body === undefined ? undefined : JSON.stringify(body) });
  if (r.status === 401 || r.status === 403) {
    if (tok && tok === S.token) dropToken();
    const ok = await askToken(tok ? "The daemon refused that token." : "");
    if (!ok) throw new Error("no token given");
    return api(method, path, body);
  }
  let data = null;
  try { data = await r.json(); } catch (_) { /* empty or non-JSON body */ }
  if (!r.ok) throw new Error((data && (data.detail || data.error)) || `${r.status} ${r.statusText}`);
  if (tok && method !== "GET" && !S.tokenConfirmed) {
    confirmToken(tok);
    reconnectSoon(); // the socket may want the token too
  }
  return data;
}



// ------------------------------------------------------------------ websocket
let ws = null;
let attempt = 0;
let reconnectTimer = null;
let reconnectAt = 0;
let reconnectPending = false; // a retry is due but waits for the token dialog to close
export function wsUrl(tok) {
  const u = new URL("ws", location.href);
  u.protocol = location.protocol === "https:" ? "wss:" : "ws:";
  u.search = tok ? `?token=${encodeURIComponent(tok)}` : "";
  u.hash = "";
  return u.toString();
}
export function connect() {
  clearTimeout(reconnectTimer);
  reconnectTimer = null;
  reconnectPending = false;
  if (loginOpen()) { reconnectPending = true; return; } // never while the user types a token
  if (!S.connected && document.body.dataset.conn !== "offline") setConn("connecting", "connecting…");
  const tok = S.token;
  let sock;
  try { sock = new WebSocket(wsUrl(tok)); } catch (_) { scheduleReconnect(); return; }
  ws = sock;
  sock.tok = tok;
  sock.onmessage = (ev) => {
    let msg;
    try { msg = JSON.parse(ev.data); } catch (_) { return; }
    if (msg.type === "hello") {
      // Only a socket the daemon accepted says hello: this is "live", and its token is good.
      attempt = 0;
      if (sock.tok) confirmToken(sock.tok);
      const wasLost = S.everLive && S.lostAt !== null;
      // A restart: the daemon's process id changed (the page is served by the daemon it
      // talks to, so every hello carries one).
      const restarted = wasLost && S.boot !== null && msg.boot !== S.boot;
      S.boot = msg.boot;
      S.everLive = true;
      S.lostAt = null;
      S.connected = true;
      S.lastMessageAt = performance.now();
      setConn("live", "live");
      if (wasLost) onDaemonBack(restarted);
    }
    handleMessage(msg);
  };
  sock.onclose = (ev) => {
    if (ws !== sock) return; // replaced on purpose
    S.connected = false;
    ws = null;
    if (S.lostAt === null) S.lostAt = performance.now();
    // The server refused the socket's token. 1008 alone is not enough: the daemon also
    // uses it for a client that fell behind, which only needs to reconnect.
    const refused = [4001, 4401, 4403].includes(ev.code) || (ev.code === 1008 && /token/i.test(ev.reason || ""));
    if (refused && sock.tok) {
      // Reading needs no token: go on read-only at once, and ask only when a command needs it.
      if (sock.tok === S.token) dropToken();
      toast("The daemon refused the access token; the page is read-only until a command asks for it.", "error");
      attempt = 0;
    }
    renderStatus();
    scheduleReconnect(refused ? 50 : null);
  };
  sock.onerror = () => { /* onclose follows and schedules the retry */ };
}
export function scheduleReconnect(fixed) {
  // Exponential backoff with jitter so a restarted daemon is not hit by every tab at once.
  const delay = fixed ?? Math.min(10000, 500 * Math.pow(2, attempt)) * (0.8 + 0.4 * Math.random());
  attempt++;
  reconnectAt = performance.now() + delay;
  clearTimeout(reconnectTimer);
  reconnectTimer = setTimeout(connect, delay);
  updateConnText();
}
export function reconnectSoon() {
  if (ws) { const old = ws; ws = null; old.close(); }
  attempt = 0;
  clearTimeout(reconnectTimer);
  reconnectTimer = setTimeout(connect, 50);
}
export function setConn(state, text) {
  document.body.dataset.conn = state;
  $("#conn").textContent = text;
}
export function updateConnText() {
  if (S.connected) {
    const quiet = (performance.now() - S.lastMessageAt) / 1000;
    if (quiet > 5) setConn("stale", `live, silent ${Math.round(quiet)} s`);
    else setConn("live", "live");
  } else if (S.lostAt !== null && (reconnectTimer || reconnectPending)) {
    const s = Math.max(0, Math.ceil((reconnectAt - performance.now()) / 1000));
    setConn("offline", reconnectPending ? "offline · waiting for the token" : `offline · retry in ${s} s`);
    const down = Math.round((performance.now() - S.lostAt) / 1000);
    $("#offline-banner").textContent = `The daemon is not answering (for ${down} s). Controls are off; `
      + `the page retries${reconnectPending ? " once the token dialog is closed" : ` in ${s} s`} and catches up when it is back.`;
  }
  renderOffline();
}
// The socket is back after a loss (a daemon restart, a network blip): catch up on what the
// page missed besides the metrics (hello's catchUp does those).
// Only a restarted daemon (a new boot id: its 3D view is a new server) gets a new frame; a
// socket dropped for falling behind, or a network blip, keeps it.
export function onDaemonBack(restarted) {
  if (restarted) reloadViser();
  else loadConfigIfMoved();
  refreshSide();
}
// The 3D view's address may have changed even after a short gap: rebuild only if it did.
async function loadConfigIfMoved() {
  try {
    const cfg = await api("GET", "api/config");
    if (cfg && S.config && cfg.viser_url !== S.config.viser_url) reloadViser();
  } catch (_) { /* the next reconnect tries again */ }
}
// The daemon answers at most `limit` rows per request (it may cap that lower): page through
// a long history until a request brings nothing new.
export const METRICS_PAGE = 10000;
let catchingUp = false;
// It stops where the socket's own rows begin (S.liveFrom, the first iteration message since
// the hello): walking on through rows the page already has would chase the live head.
let catchUpAgain = false;
// The daemon's log can lag behind its socket (it commits rows in batches, and a loaded
// machine delays that): a page that got nothing, or an error, looks again a few times.
const CATCHUP_RETRIES = 10, CATCHUP_RETRY_MS = 1000;
let catchUpTries = 0;
export function resetCatchUp() { catchUpTries = 0; }
// The newest row the page holds from before the socket's own rows began.
export function historyHead() {
  const lim = isNum(S.liveFrom) ? S.liveFrom : Infinity;
  for (let i = S.metrics.length - 1; i >= 0; i--) if (S.metrics[i].iteration < lim) return S.metrics[i].iteration;
  return -1;
}
export async function catchUp() {
  if (catchingUp) { catchUpAgain = true; return; } // a reconnect meanwhile: once more after
  catchingUp = true;
  catchUpAgain = false;
  let retry = false;
  try {
    let since = historyHead();
    for (let page = 0; page < 100; page++) {
      if (isNum(S.liveFrom) && Math.max(since, 0) >= S.liveFrom - 1) break; // iterations count from 1
      const res = await api("GET", `api/metrics?since=${since}&limit=${METRICS_PAGE}`);
      const rows = res && Array.isArray(res.metrics) ? res.metrics.filter((m) => m && isNum(m.iteration)) : [];
      if (!rows.length) {
        // Nothing yet, though the socket has gone past: the log has not caught up.
        retry = isNum(S.liveFrom) && Math.max(since, 0) < S.liveFrom - 1;
        break;
      }
      addMetrics(rows);
      redrawCharts();
      since = rows.reduce((a, m) => Math.max(a, m.iteration), since);
    }
  } catch (e) {
    retry = true;
    if (catchUpTries >= CATCHUP_RETRIES) toast(`Could not load the metrics history: ${e.message}`, "error");
  } finally {
    catchingUp = false;
    if (catchUpAgain) catchUp();
    else if (retry && catchUpTries < CATCHUP_RETRIES) {
      catchUpTries++;
      setTimeout(catchUp, CATCHUP_RETRY_MS);
    }
  }
}
