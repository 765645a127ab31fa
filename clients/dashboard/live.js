// The live telemetry: the WebSocket /v1/telemetry (opened with a one-time ticket), or per-robot SSE
// /v1/robots/{robot}/telemetry read with fetch so that the bearer token can be sent; each message
// updates the robots' poses, the last telemetry and the plots' history.
import { ApiError, apiFailed, headers } from "./api.js";
import { $, ACTIVE_STATES, HISTORY_SPAN, S, finite, triple } from "./state.js";
import { renderGoals } from "./tables.js";
import { loadTrajectory } from "./trajectories.js";

const LIVE_STALE = 3000; // [ms] without a live message before the stream is reopened
const SSE_MAX_STREAMS = 4; // per-robot SSE streams when the WebSocket is not available

// `?live=sse` skips the WebSocket and reads the per-robot Server-Sent Events streams instead.
const FORCE_SSE = new URLSearchParams(location.search).get("live") === "sse";
let ws = null, wsFailed = false, lastLive = 0;
const sseStreams = new Map(); // robot -> AbortController
export function liveBadge() {
  const b = $("#live");
  b.dataset.state = S.liveMode === "off" ? "off" : "ok";
  b.textContent = "live: " + S.liveMode;
}
export function ensureLive() {
  const now = Date.now();
  if (ws || (S.liveMode.startsWith("sse") && now - lastLive < LIVE_STALE)) {
    if (S.liveMode.startsWith("sse")) openSseForRobots();
    return;
  }
  if (!wsFailed && !FORCE_SSE) openWebSocket(); else openSseForRobots();
}
async function openWebSocket() {
  // A browser cannot put the token in a WebSocket header, and a token in the URL would reach logs:
  // trade it (in a header) for a one-time ticket, valid for a few seconds, and put that in the URL.
  const proto = location.protocol === "https:" ? "wss:" : "ws:";
  let q = "";
  ws = {}; // placeholder while the ticket is fetched, so ensureLive does not open a second socket
  try {
    const r = await fetch("/v1/telemetry/ticket", { method: "POST", headers: headers() });
    if (r.ok) q = "?ticket=" + encodeURIComponent((await r.json()).ticket);
  } catch { /* the open below fails and SSE takes over */ }
  let opened = false;
  try {
    ws = new WebSocket(`${proto}//${location.host}/v1/telemetry${q}`);
  } catch { ws = null; wsFailed = true; openSseForRobots(); return; }
  ws.onopen = () => { opened = true; S.liveMode = "websocket"; liveBadge(); };
  ws.onmessage = (ev) => { try { onLive(JSON.parse(ev.data)); } catch { /* not JSON: ignore */ } };
  ws.onclose = () => {
    ws = null;
    if (!opened) wsFailed = true; // not offered or refused: use SSE from now on
    S.liveMode = "off"; liveBadge();
    setTimeout(ensureLive, 1000);
  };
  ws.onerror = () => { /* onclose follows */ };
}
function openSseForRobots() {
  const ids = [...S.robots.values()].filter((r) => r.online).map((r) => r.id).sort();
  const wanted = new Set(
    [S.selected, ...ids].filter((id) => id && S.robots.has(id)).slice(0, SSE_MAX_STREAMS));
  for (const [id, ctl] of sseStreams) if (!wanted.has(id)) { ctl.abort(); sseStreams.delete(id); }
  for (const id of wanted) if (!sseStreams.has(id)) openSse(id);
}
async function openSse(robot) {
  const ctl = new AbortController();
  sseStreams.set(robot, ctl);
  try {
    const resp = await fetch(`/v1/robots/${encodeURIComponent(robot)}/telemetry`, {
      headers: headers({ Accept: "text/event-stream" }), signal: ctl.signal,
    });
    if (!resp.ok || !resp.body) throw new ApiError(resp.status, null, "telemetry stream refused");
    S.liveMode = "sse"; liveBadge();
    const reader = resp.body.pipeThrough(new TextDecoderStream()).getReader();
    let buf = "", event = "message", data = [];
    for (;;) {
      const { value, done } = await reader.read();
      if (done) break;
      buf += value;
      let nl;
      while ((nl = buf.indexOf("\n")) >= 0) {
        const line = buf.slice(0, nl).replace(/\r$/, "");
        buf = buf.slice(nl + 1);
        if (line === "") {
          if (data.length) {
            try { onLive(JSON.parse(data.join("\n")), event, robot); } catch { /* ignore */ }
          }
          event = "message"; data = [];
        } else if (line.startsWith("data:")) data.push(line.slice(5).replace(/^ /, ""));
        else if (line.startsWith("event:")) event = line.slice(6).trim();
      }
    }
  } catch (e) {
    if (e.name === "AbortError") return;
    if (e instanceof ApiError && e.status) apiFailed(e);
  } finally {
    if (sseStreams.get(robot) === ctl) sseStreams.delete(robot);
    if (!sseStreams.size) { S.liveMode = "off"; liveBadge(); }
  }
  setTimeout(ensureLive, 1000);
}
// One live message: telemetry, status or pose, possibly wrapped as {type|event, data|payload}.
function onLive(msg, event, robotHint) {
  if (!msg || typeof msg !== "object") return;
  let kind = event && event !== "message" ? event : null;
  if ((msg.type || msg.event || msg.kind) && (msg.data || msg.payload) && typeof (msg.data || msg.payload) === "object") {
    kind = msg.type || msg.event || msg.kind;
    robotHint = msg.robot || robotHint;
    msg = msg.data || msg.payload;
  }
  if (!kind) kind = msg.type || (Array.isArray(msg.pose) ? "telemetry" : finite(msg.x) ? "pose" : "status");
  const robot = msg.robot || robotHint;
  if (!robot) return;
  S.messages += 1; lastLive = Date.now();
  const rec = S.robots.get(robot);
  if (kind === "telemetry") {
    S.live.set(robot, msg);
    const pose = triple(msg.pose);
    if (rec && pose) { rec.pose = pose; rec.pose_t = msg.t || rec.pose_t; }
    if (rec && msg.goal_id && ACTIVE_STATES.has(msg.state)) rec.current_goal = msg.goal_id;
    pushHistory(robot, msg);
    if (msg.goal_id) loadTrajectory(msg.goal_id);
  } else if (kind === "pose") {
    const pose = triple(msg);
    if (rec && pose) { rec.pose = pose; rec.pose_t = msg.t || rec.pose_t; }
  } else if (kind === "status") {
    const g = S.goals.find((x) => x.id === msg.goal_id);
    if (g && msg.state) { g.state = msg.state; g.reason = msg.reason ?? g.reason; renderGoals(); }
  }
}
function pushHistory(robot, m) {
  const t = finite(m.t) ? m.t : Date.now() / 1000;
  const e = Array.isArray(m.error) ? m.error : [NaN, NaN, NaN];
  const c = Array.isArray(m.cmd) ? m.cmd : [NaN, NaN];
  let h = S.history.get(robot);
  if (!h) { h = []; S.history.set(robot, h); }
  h.push({ t, ex: e[0], ey: e[1], eth: e[2], v: c[0], w: c[1] });
  while (h.length && h[0].t < t - HISTORY_SPAN) h.shift();
}
// A new token: close the streams opened with the old one and try the WebSocket again.
export function restartLive() {
  if (ws && ws.close) ws.close();
  wsFailed = false;
  for (const ctl of sseStreams.values()) ctl.abort();
  sseStreams.clear();
}
