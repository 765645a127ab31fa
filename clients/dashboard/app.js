// refcart dashboard: a live map, goals by click-and-drag, the goal list and live plots.
// Plain browser JavaScript, no build step, no external resources.  Talks only to the public API:
// the /v1 REST routes and the live telemetry (WebSocket /v1/telemetry, or per-robot SSE
// /v1/robots/{robot}/telemetry read with fetch so that the bearer token can be sent).
"use strict";

(() => {
  // ------------------------------------------------------------------ constants
  const TOKEN_KEY = "refcart.token";
  const MODE_KEY = "refcart.mode";
  const ROBOTS_PERIOD = 1000; // [ms] GET /v1/robots
  const GOALS_PERIOD = 1500; // [ms] GET /v1/goals
  const MAP_PERIOD = 10000; // [ms] GET /v1/map (a new version is redrawn)
  const TRAFFIC_PERIOD = 1000; // [ms] GET /v1/traffic (the other carts' reservations, waiting goals)
  const HISTORY_SPAN = 30; // [s] shown on the plots
  const DRAG_MIN_PX = 8; // below this a click keeps the robot's current heading
  const PICK_RADIUS_PX = 14; // a press this close to a cart selects it instead of starting a goal
  const LIVE_STALE = 3000; // [ms] without a live message before the stream is reopened
  const SSE_MAX_STREAMS = 4; // per-robot SSE streams when the WebSocket is not available
  const MAP_FRAME_MS = 40; // [ms] map redraw period (25 fps; every frame while dragging)
  const PLOT_FRAME_MS = 100; // [ms] plot redraw period
  const ACTIVE_STATES = new Set(["accepted", "executing", "parking"]);
  const COLORS = ["#2b6cb0", "#c05621", "#2f855a", "#805ad5", "#b83280", "#2c7a7b", "#975a16", "#4a5568"];
  // Footprint [m] in the cart frame (x forward from the mid-axle point M) when the map gives none:
  // the planner's default circle would hide the heading, so a cart-like rectangle is drawn.
  const DEFAULT_FOOTPRINT = [[-0.15, -0.2], [0.3, -0.2], [0.3, 0.2], [-0.15, 0.2]];
  const DEFAULT_BOUNDS = [-5, -5, 5, 5]; // [m] shown before anything is known
  const FREE_SPACE_MARGIN = 2.0; // [m] around carts and goals when no map is loaded

  // ------------------------------------------------------------------ state
  const S = {
    token: "",
    map: null, // {format, version, bounds, obstacles, footprint}
    robots: new Map(), // id -> robot record from GET /v1/robots merged with live data
    live: new Map(), // id -> last telemetry {t, pose, reference, error, cmd, state, goal_id, progress}
    history: new Map(), // id -> [{t, ex, ey, eth, v, w}]
    goals: [],
    traffic: { reservations: [], waiting: [], offset: 0 }, // GET /v1/traffic; offset [s] service - page clock
    showTraffic: true,
    drawnTraffic: { reservations: [], moving: [], waiting: [] }, // robots drawn at the last frame (tests)
    trajectories: new Map(), // goal id -> {x, y, v, cusps} | "pending" | "none"
    selected: null,
    fleet: "", // ids of the robots listed, to refit the view when they change
    view: null, // {cx, cy, scale} world centre [m] and [px/m]
    userView: false,
    drag: null,
    conn: "connecting",
    liveMode: "off",
    messages: 0, // live messages received
    apiErrors: 0,
  };
  window.refcart = S; // read-only window into the state, for people debugging in the console

  const $ = (sel) => document.querySelector(sel);
  const mapCanvas = $("#map");
  const errCanvas = $("#plot-error");
  const spdCanvas = $("#plot-speed");

  // ------------------------------------------------------------------ small helpers
  const finite = (v) => typeof v === "number" && Number.isFinite(v);
  const wrap = (a) => { const t = Math.atan2(Math.sin(a), Math.cos(a)); return t <= -Math.PI ? Math.PI : t; };
  const fmt = (v, d = 2) => (finite(v) ? v.toFixed(d) : "–");
  const shortId = (id) => (id ? String(id).slice(0, 8) : "–");
  const colorOf = (id) => {
    const ids = [...S.robots.keys()].sort();
    const i = ids.indexOf(id);
    return COLORS[(i < 0 ? 0 : i) % COLORS.length];
  };
  function el(tag, attrs = {}, ...children) {
    const e = document.createElement(tag);
    for (const [k, v] of Object.entries(attrs)) {
      if (k === "class") e.className = v;
      else if (k === "dataset") Object.assign(e.dataset, v);
      else if (k === "style") Object.assign(e.style, v); // CSSOM, not a style attribute: the CSP allows it
      else e.setAttribute(k, v);
    }
    for (const c of children) e.append(c instanceof Node ? c : document.createTextNode(String(c)));
    return e;
  }
  function triple(p) {
    if (Array.isArray(p) && p.length >= 3 && p.slice(0, 3).every(finite)) return [p[0], p[1], p[2]];
    if (p && finite(p.x) && finite(p.y) && finite(p.theta)) return [p.x, p.y, p.theta];
    return null;
  }
  function say(text, isError = false) {
    const m = $("#message");
    m.textContent = text;
    m.classList.toggle("error", isError);
  }

  // ------------------------------------------------------------------ REST
  class ApiError extends Error {
    constructor(status, code, detail, field) {
      super(`${status ? "HTTP " + status + " " : ""}${code ? code + ": " : ""}${field ? field + ": " : ""}${detail}`);
      this.status = status; this.code = code; this.field = field;
    }
  }
  function headers(extra = {}) {
    const h = { Accept: "application/json", ...extra };
    if (S.token) h.Authorization = "Bearer " + S.token;
    return h;
  }
  async function api(method, path, body) {
    let resp;
    try {
      resp = await fetch(path, {
        method, headers: headers(body === undefined ? {} : { "Content-Type": "application/json" }),
        body: body === undefined ? undefined : JSON.stringify(body),
      });
    } catch (e) {
      throw new ApiError(0, "UNREACHABLE", "cannot reach the service (" + e.message + ")");
    }
    const text = await resp.text();
    let data = null;
    try { data = text ? JSON.parse(text) : null; } catch { data = text; }
    if (!resp.ok) {
      let code = null, detail = resp.statusText || "request failed", field = null;
      if (data && typeof data === "object") {
        const d = data.error && typeof data.error === "object" ? data.error : data;
        code = d.code || d.reason || null;
        if (typeof d.detail === "string") detail = d.detail;
        else if (Array.isArray(d.detail) && d.detail[0]) {
          detail = d.detail[0].msg || detail;
          field = (d.detail[0].loc || []).filter((x) => x !== "body").join(".");
        }
        if (Array.isArray(d.errors) && d.errors[0]) field = field || d.errors[0].field;
      }
      throw new ApiError(resp.status, code, detail, field);
    }
    return data;
  }
  function setConn(state, text) {
    S.conn = state;
    const b = $("#conn");
    b.dataset.state = state;
    b.textContent = text;
  }
  function apiFailed(e) {
    S.apiErrors += 1;
    if (e.status === 401 || e.status === 403) {
      setConn("auth", "token needed");
      say(`${e.message} — paste the token printed by \`refcart up\` (make run) in the box at the top right`, true);
      return;
    }
    if (e.status === 0) setConn("error", "service unreachable");
    else setConn("error", "API error");
    say(e.message, true);
  }

  // ------------------------------------------------------------------ polling
  async function pollRobots() {
    try {
      const data = await api("GET", "/v1/robots");
      const items = Array.isArray(data) ? data : (data.items || data.robots || []);
      const seen = new Set();
      for (const r of items) {
        const id = r.id || r.robot;
        if (!id) continue;
        seen.add(id);
        const prev = S.robots.get(id) || {};
        const pose = triple(r.pose);
        const rec = { ...prev, id, online: !!r.online, current_goal: r.current_goal ?? null,
          goal_state: r.goal_state ?? null, last_seen: r.last_seen ?? null };
        // A live telemetry pose newer than the polled one wins.
        const liveT = prev.pose_t || 0;
        const polledT = r.pose && finite(r.pose.t) ? r.pose.t : 0;
        if (pose && (!prev.pose || polledT >= liveT)) { rec.pose = pose; rec.pose_t = polledT; }
        S.robots.set(id, rec);
      }
      for (const id of [...S.robots.keys()]) if (!seen.has(id)) S.robots.delete(id);
      const fleet = [...seen].sort().join(",");
      if (fleet !== S.fleet) { S.fleet = fleet; if (!S.userView) fitView(); } // a cart came or went
      if (!S.selected || !S.robots.has(S.selected)) S.selected = [...S.robots.keys()].sort()[0] || null;
      setConn("ok", "connected");
      renderRobots();
      ensureLive();
    } catch (e) { apiFailed(e); }
  }
  async function pollGoals() {
    try {
      const data = await api("GET", "/v1/goals?limit=50");
      S.goals = Array.isArray(data) ? data : (data.items || []);
      renderGoals();
      for (const r of S.robots.values()) if (r.current_goal) loadTrajectory(r.current_goal);
    } catch (e) { apiFailed(e); }
  }
  async function pollMap() {
    try {
      const m = await api("GET", "/v1/map");
      if (S.map && S.map.version === m.version && S.map.format === m.format) return;
      const doc = m.map && typeof m.map === "object" ? m.map : {};
      const summary = m.summary && typeof m.summary === "object" ? m.summary : {};
      let b = doc.bounds || summary.bounds || null;
      if (b && !Array.isArray(b)) b = [b.x_min, b.y_min, b.x_max, b.y_max];
      S.map = {
        format: m.format, version: m.version,
        bounds: Array.isArray(b) && b.length === 4 && b.every(finite) ? b : null,
        obstacles: Array.isArray(doc.obstacles) ? doc.obstacles : [],
        footprint: footprintPolygon(doc.footprint || summary.footprint),
        image: null,
      };
      if (m.format === "ros" && typeof m.image === "string") S.map.image = await occupancyImage(m.image);
      if (!S.userView) fitView();
    } catch (e) { apiFailed(e); }
  }
  // The planner's footprint ({radius} or {front, rear, width}) as a polygon about M [m].
  function footprintPolygon(fp) {
    if (!fp || typeof fp !== "object") return null;
    if (finite(fp.radius) && fp.radius > 0) {
      const n = 20;
      return Array.from({ length: n }, (_, i) => {
        const a = (2 * Math.PI * i) / n;
        return [fp.radius * Math.cos(a), fp.radius * Math.sin(a)];
      });
    }
    let front = fp.front, rear = fp.rear ?? 0;
    if (finite(fp.length)) { front = fp.length / 2; rear = fp.length / 2; }
    if (finite(front) && finite(rear) && finite(fp.width) && fp.width > 0) {
      const hw = fp.width / 2;
      return [[-rear, -hw], [front, -hw], [front, hw], [-rear, hw]];
    }
    return null;
  }
  // A ROS occupancy image (base64 PGM or PNG) as a canvas: occupied cells dark, free cells clear.
  async function occupancyImage(b64) {
    try {
      const bytes = Uint8Array.from(atob(b64), (c) => c.charCodeAt(0));
      let w, h, gray;
      if (bytes[0] === 0x50 && bytes[1] === 0x35) { // "P5": binary PGM
        const tok = []; let i = 2;
        while (tok.length < 3) {
          while (i < bytes.length && /\s/.test(String.fromCharCode(bytes[i]))) i++;
          if (bytes[i] === 0x23) { while (i < bytes.length && bytes[i] !== 0x0a) i++; continue; }
          let t = "";
          while (i < bytes.length && !/\s/.test(String.fromCharCode(bytes[i]))) t += String.fromCharCode(bytes[i++]);
          tok.push(parseInt(t, 10));
        }
        [w, h] = tok; const maxv = tok[2] || 255; i += 1;
        gray = (k) => bytes[i + k] / maxv;
      } else {
        const img = new Image();
        img.src = "data:image/png;base64," + b64;
        await img.decode();
        w = img.naturalWidth; h = img.naturalHeight;
        const c0 = document.createElement("canvas"); c0.width = w; c0.height = h;
        const g0 = c0.getContext("2d"); g0.drawImage(img, 0, 0);
        const px = g0.getImageData(0, 0, w, h).data;
        gray = (k) => px[4 * k] / 255;
      }
      const c = document.createElement("canvas"); c.width = w; c.height = h;
      const g = c.getContext("2d");
      const out = g.createImageData(w, h);
      for (let k = 0; k < w * h; k++) {
        const occ = 1 - gray(k); // ROS: dark = occupied
        out.data[4 * k] = 74; out.data[4 * k + 1] = 85; out.data[4 * k + 2] = 104;
        out.data[4 * k + 3] = occ > 0.65 ? 170 : occ > 0.196 ? 50 : 0;
      }
      g.putImageData(out, 0, 0);
      return c;
    } catch (e) {
      say("cannot draw the map image: " + e.message, true);
      return null;
    }
  }
  // Only planned paths have samples (GET .../trajectory answers 404 NO_TRAJECTORY for park and point).
  async function loadTrajectory(goalId) {
    if (!goalId || S.trajectories.has(goalId)) return;
    const goal = S.goals.find((g) => g.id === goalId);
    if (!goal) return; // not listed yet: the next goal poll asks again
    if (!goal.trajectory || goal.trajectory.kind !== "trajectory") { S.trajectories.set(goalId, "none"); return; }
    if (goal.state === "waiting") return; // not scheduled yet (traffic): no reference until it is; ask again later
    S.trajectories.set(goalId, "pending");
    try {
      const tr = await api("GET", `/v1/goals/${encodeURIComponent(goalId)}/trajectory`);
      const x = tr.x || [], y = tr.y || [], v = tr.v || [];
      S.trajectories.set(goalId, { x, y, v, kind: tr.kind, cusps: cusps(v) });
    } catch (e) {
      S.trajectories.set(goalId, "none");
      apiFailed(e);
    }
  }
  function cusps(v) { // indices where the speed changes sign
    const out = []; let sign = 0;
    for (let i = 0; i < v.length; i++) {
      const s = v[i] > 1e-6 ? 1 : v[i] < -1e-6 ? -1 : 0;
      if (s && sign && s !== sign) out.push(i);
      if (s) sign = s;
    }
    return out;
  }

  // ------------------------------------------------------------------ live telemetry
  // `?live=sse` skips the WebSocket and reads the per-robot Server-Sent Events streams instead.
  const FORCE_SSE = new URLSearchParams(location.search).get("live") === "sse";
  let ws = null, wsFailed = false, lastLive = 0;
  const sseStreams = new Map(); // robot -> AbortController
  function liveBadge() {
    const b = $("#live");
    b.dataset.state = S.liveMode === "off" ? "off" : "ok";
    b.textContent = "live: " + S.liveMode;
  }
  function ensureLive() {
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

  // ------------------------------------------------------------------ view transform
  function canvasSize(c) {
    const r = c.getBoundingClientRect();
    const dpr = window.devicePixelRatio || 1;
    const w = Math.max(1, Math.round(r.width * dpr)), h = Math.max(1, Math.round(r.height * dpr));
    if (c.width !== w || c.height !== h) { c.width = w; c.height = h; }
    return { w: r.width, h: r.height, dpr };
  }
  // What the view must hold: the map's bounds (or, without a map, a margin around the carts) and
  // every cart and goal.
  function worldBounds() {
    const pts = [];
    for (const r of S.robots.values()) if (r.pose) pts.push(r.pose);
    for (const g of S.goals) if (ACTIVE_STATES.has(g.state) && triple(g.pose)) pts.push(g.pose);
    let b;
    if (S.map && S.map.bounds) b = [...S.map.bounds];
    else if (pts.length) b = [Infinity, Infinity, -Infinity, -Infinity];
    else b = [...DEFAULT_BOUNDS];
    const m = S.map && S.map.bounds ? 0.5 : FREE_SPACE_MARGIN;
    for (const p of pts) {
      b[0] = Math.min(b[0], p[0] - m); b[1] = Math.min(b[1], p[1] - m);
      b[2] = Math.max(b[2], p[0] + m); b[3] = Math.max(b[3], p[1] + m);
    }
    return b;
  }
  function fitView() {
    const { w, h } = canvasSize(mapCanvas);
    const b = worldBounds();
    const scale = 0.94 * Math.min(w / Math.max(b[2] - b[0], 0.1), h / Math.max(b[3] - b[1], 0.1));
    S.view = { cx: (b[0] + b[2]) / 2, cy: (b[1] + b[3]) / 2, scale };
  }
  // World [m] -> CSS pixels of the map canvas (y up on the map).
  function toScreen(x, y) {
    const { w, h } = canvasSize(mapCanvas);
    const v = S.view;
    return [w / 2 + (x - v.cx) * v.scale, h / 2 - (y - v.cy) * v.scale];
  }
  function toWorld(px, py) {
    const { w, h } = canvasSize(mapCanvas);
    const v = S.view;
    return [v.cx + (px - w / 2) / v.scale, v.cy - (py - h / 2) / v.scale];
  }
  S.toScreen = toScreen; S.toWorld = toWorld;

  async function pollTraffic() {
    try {
      const t = await api("GET", "/v1/traffic");
      const now = Date.now() / 1000;
      S.traffic = { reservations: Array.isArray(t.reservations) ? t.reservations : [],
        waiting: Array.isArray(t.waiting) ? t.waiting : [], offset: finite(t.time) ? t.time - now : 0 };
    } catch (e) { apiFailed(e); }
  }
  const waitingOf = (id) => S.traffic.waiting.find((w) => w.robot === id) || null;

  // ------------------------------------------------------------------ map drawing
  function drawTraffic(g) { // the other carts' reservations: where their reference carts may be from now on
    const drawn = [], moving = [];
    if (S.showTraffic) {
      const now = Date.now() / 1000 + S.traffic.offset;
      const scale = S.view.scale;
      for (const r of S.traffic.reservations) {
        if (r.robot === S.selected) continue;
        const color = colorOf(r.robot);
        g.save(); g.globalAlpha = 0.16; g.fillStyle = color; g.strokeStyle = color; g.setLineDash([]);
        const fp = r.footprints || {};
        const ts = Array.isArray(fp.t) ? fp.t : [];
        const pts = [];
        for (let i = 0; i < ts.length; i++) if (ts[i] >= now || i === ts.length - 1) pts.push(toScreen(fp.x[i], fp.y[i]));
        if (pts.length > 1 && finite(r.radius)) { // the swept footprints still ahead, as one wide stroke
          g.lineWidth = 2 * r.radius * scale; g.lineCap = "round"; g.lineJoin = "round";
          g.beginPath(); g.moveTo(...pts[0]); for (const p of pts.slice(1)) g.lineTo(...p); g.stroke();
          moving.push(r.robot);
        }
        for (const reg of r.regions || []) {
          if (reg.role === "head" && finite(r.t_start) && r.t_start < now) continue; // it has left its start
          if (!Array.isArray(reg.polygon) || reg.polygon.length < 3) continue;
          g.beginPath(); g.moveTo(...toScreen(...reg.polygon[0]));
          for (const p of reg.polygon.slice(1)) g.lineTo(...toScreen(...p));
          g.closePath(); g.fill();
        }
        g.restore();
        drawn.push(r.robot);
      }
    }
    S.drawnTraffic.reservations = drawn;
    S.drawnTraffic.moving = moving;
  }
  function drawWaiting(g) { // a cart whose goal waits for traffic: a dashed ring and what it waits for
    const drawn = [];
    for (const w of S.traffic.waiting) {
      const r = S.robots.get(w.robot);
      if (!r || !r.pose) continue;
      const [px, py] = toScreen(r.pose[0], r.pose[1]);
      g.save(); g.strokeStyle = "#d08c00"; g.lineWidth = 2.5; g.setLineDash([6, 4]);
      g.beginPath(); g.arc(px, py, Math.max(14, 0.45 * S.view.scale), 0, 2 * Math.PI); g.stroke();
      g.fillStyle = "#8a5a00"; g.font = "bold 12px system-ui";
      const by = (w.blocking || []).length ? ` for ${w.blocking.join(", ")}` : "";
      g.fillText(`waiting${by}`, px + 10, py + 22);
      g.restore();
      drawn.push(w.robot);
    }
    S.drawnTraffic.waiting = drawn;
  }
  function drawMap() {
    if (!S.view) fitView();
    const { w, h, dpr } = canvasSize(mapCanvas);
    const g = mapCanvas.getContext("2d");
    g.setTransform(dpr, 0, 0, dpr, 0, 0);
    g.clearRect(0, 0, w, h);
    drawGrid(g, w, h);
    if (S.map && S.map.bounds) {
      const [x0, y0, x1, y1] = S.map.bounds;
      const [a, b] = toScreen(x0, y1), [c, d] = toScreen(x1, y0);
      g.strokeStyle = "#8a94a3"; g.lineWidth = 1.5; g.setLineDash([]);
      g.strokeRect(a, b, c - a, d - b);
    }
    if (S.map && S.map.image && S.map.bounds) {
      const [x0, y0, x1, y1] = S.map.bounds;
      const [a, b] = toScreen(x0, y1), [c, d] = toScreen(x1, y0);
      g.imageSmoothingEnabled = false;
      g.drawImage(S.map.image, a, b, c - a, d - b);
    }
    for (const o of (S.map ? S.map.obstacles : [])) drawObstacle(g, o);
    const ids = [...S.robots.keys()].sort();
    drawTraffic(g);
    for (const id of ids) drawPlan(g, id);
    for (const id of ids) drawRobot(g, id);
    drawWaiting(g);
    for (const id of ids) drawCusps(g, id); // on top: a cusp is often under the cart
    if (S.drag) drawDrag(g);
    drawLegend(g, w, h);
  }
  function drawGrid(g, w, h) {
    const step = niceStep(60 / S.view.scale);
    const [x0, y1] = toWorld(0, 0), [x1, y0] = toWorld(w, h);
    g.lineWidth = 1; g.strokeStyle = "#eceff3"; g.fillStyle = "#a0a8b3"; g.font = "10px system-ui";
    g.beginPath();
    for (let x = Math.ceil(x0 / step) * step; x <= x1; x += step) {
      const [px] = toScreen(x, 0); g.moveTo(px, 0); g.lineTo(px, h);
    }
    for (let y = Math.ceil(y0 / step) * step; y <= y1; y += step) {
      const [, py] = toScreen(0, y); g.moveTo(0, py); g.lineTo(w, py);
    }
    g.stroke();
    for (let x = Math.ceil(x0 / step) * step; x <= x1; x += step) {
      const [px] = toScreen(x, 0); g.fillText(`${+x.toFixed(3)}`, px + 2, h - 4);
    }
    for (let y = Math.ceil(y0 / step) * step; y <= y1; y += step) {
      const [, py] = toScreen(0, y); g.fillText(`${+y.toFixed(3)}`, 3, py - 2);
    }
  }
  function niceStep(raw) {
    const p = Math.pow(10, Math.floor(Math.log10(raw)));
    for (const m of [1, 2, 5, 10]) if (m * p >= raw) return m * p;
    return 10 * p;
  }
  // Planner obstacles: {"polygon": [[x, y], ...]} or {"circle": [x, y, r]} [m].
  function drawObstacle(g, o) {
    if (!o || typeof o !== "object") return;
    g.fillStyle = "rgba(74, 85, 104, 0.55)"; g.strokeStyle = "#4a5568"; g.lineWidth = 1; g.setLineDash([]);
    const c = o.circle;
    if (Array.isArray(c) && c.length === 3 && c.every(finite)) {
      const [px, py] = toScreen(c[0], c[1]);
      g.beginPath(); g.arc(px, py, Math.max(1, c[2] * S.view.scale), 0, 2 * Math.PI); g.fill(); g.stroke();
      return;
    }
    const pts = o.polygon;
    if (Array.isArray(pts) && pts.length >= 3) {
      g.beginPath();
      pts.forEach((p, i) => { const [px, py] = toScreen(p[0], p[1]); i ? g.lineTo(px, py) : g.moveTo(px, py); });
      g.closePath(); g.fill(); g.stroke();
    }
  }
  function footprint() { return (S.map && S.map.footprint) || DEFAULT_FOOTPRINT; }
  function cartPath(g, pose) {
    const [x, y, th] = pose, c = Math.cos(th), s = Math.sin(th);
    g.beginPath();
    footprint().forEach(([u, v], i) => {
      const [px, py] = toScreen(x + u * c - v * s, y + u * s + v * c);
      i ? g.lineTo(px, py) : g.moveTo(px, py);
    });
    g.closePath();
  }
  function drawHeading(g, pose, color, len = 0.35) {
    const [x, y, th] = pose;
    const [a, b] = toScreen(x, y), [c, d] = toScreen(x + len * Math.cos(th), y + len * Math.sin(th));
    g.strokeStyle = color; g.lineWidth = 2; g.setLineDash([]);
    g.beginPath(); g.moveTo(a, b); g.lineTo(c, d); g.stroke();
    g.beginPath(); g.arc(a, b, 2.5, 0, 2 * Math.PI); g.fillStyle = color; g.fill();
  }
  function drawRobot(g, id) {
    const r = S.robots.get(id);
    if (!r || !r.pose) return;
    const color = colorOf(id);
    const tel = S.live.get(id);
    const ref = tel && triple(tel.reference);
    if (ref && tel.state && ACTIVE_STATES.has(tel.state) && tel.goal_id) { // the reference cart, as a ghost
      g.save(); g.globalAlpha = 0.45; g.setLineDash([4, 3]);
      cartPath(g, ref); g.strokeStyle = color; g.lineWidth = 1.5; g.stroke();
      g.restore();
      drawHeading(g, ref, color + "88", 0.25);
    }
    cartPath(g, r.pose);
    g.fillStyle = color + (r.online ? "cc" : "44"); g.fill();
    g.strokeStyle = id === S.selected ? "#111" : color; g.lineWidth = id === S.selected ? 2.5 : 1.5;
    g.setLineDash([]); g.stroke();
    drawHeading(g, r.pose, "#fff");
    const [px, py] = toScreen(r.pose[0], r.pose[1]);
    g.fillStyle = "#1d232b"; g.font = "12px system-ui"; g.fillText(id + (r.online ? "" : " (offline)"), px + 10, py - 12);
  }
  function drawPlan(g, id) {
    const r = S.robots.get(id);
    if (!r || !r.current_goal) return;
    const color = colorOf(id);
    const goal = S.goals.find((x) => x.id === r.current_goal);
    const tr = currentTrajectory(id);
    if (tr && tr.x.length > 1) {
      g.lineWidth = 2.5; g.strokeStyle = color;
      // One polyline per run of samples in the same direction: forward solid, reverse dashed.
      let i = 1;
      while (i < tr.x.length) {
        const reverse = tr.v[i] < -1e-6;
        g.setLineDash(reverse ? [7, 5] : []);
        g.beginPath();
        const [a, b] = toScreen(tr.x[i - 1], tr.y[i - 1]);
        g.moveTo(a, b);
        while (i < tr.x.length && (tr.v[i] < -1e-6) === reverse) {
          const [c, d] = toScreen(tr.x[i], tr.y[i]);
          g.lineTo(c, d); i++;
        }
        g.stroke();
      }
      g.setLineDash([]);
    }
    const gp = goal && triple(goal.pose);
    if (gp) {
      g.save(); g.globalAlpha = 0.8; g.setLineDash([2, 3]);
      cartPath(g, gp); g.strokeStyle = color; g.lineWidth = 1; g.stroke(); g.restore();
      drawArrow(g, gp, color);
    }
  }
  function currentTrajectory(id) {
    const r = S.robots.get(id);
    const tr = r && r.current_goal ? S.trajectories.get(r.current_goal) : null;
    return tr && typeof tr === "object" ? tr : null;
  }
  function drawCusps(g, id) { // where the planned path reverses direction
    const tr = currentTrajectory(id);
    if (!tr) return;
    for (const i of tr.cusps) {
      const [px, py] = toScreen(tr.x[i], tr.y[i]);
      g.fillStyle = "#dd6b20"; g.strokeStyle = "#fff"; g.lineWidth = 1.5; g.setLineDash([]);
      g.beginPath(); g.moveTo(px, py - 7); g.lineTo(px + 7, py); g.lineTo(px, py + 7); g.lineTo(px - 7, py);
      g.closePath(); g.fill(); g.stroke();
    }
  }
  function drawLegend(g, w, h) {
    const x = w - 272, y = h - 16;
    g.save();
    g.fillStyle = "rgba(255,255,255,0.85)"; g.fillRect(x - 8, y - 13, 276, 20);
    g.font = "11px system-ui"; g.fillStyle = "#4a5568"; g.strokeStyle = "#4a5568"; g.lineWidth = 2;
    g.setLineDash([]); g.beginPath(); g.moveTo(x, y - 3); g.lineTo(x + 18, y - 3); g.stroke();
    g.fillText("forward", x + 22, y);
    g.setLineDash([5, 3]); g.beginPath(); g.moveTo(x + 70, y - 3); g.lineTo(x + 88, y - 3); g.stroke();
    g.setLineDash([]); g.fillText("reverse", x + 92, y);
    g.fillStyle = "#dd6b20"; g.beginPath();
    g.moveTo(x + 146, y - 8); g.lineTo(x + 151, y - 3); g.lineTo(x + 146, y + 2); g.lineTo(x + 141, y - 3);
    g.closePath(); g.fill();
    g.fillStyle = "#4a5568"; g.fillText("cusp", x + 155, y);
    g.setLineDash([3, 2]); g.lineWidth = 1; g.strokeRect(x + 186, y - 9, 12, 10);
    g.setLineDash([]); g.fillText("reference", x + 202, y);
    g.restore();
  }
  function drawArrow(g, pose, color) {
    const [x, y, th] = pose;
    const [a, b] = toScreen(x, y);
    const L = 22, ang = -th; // screen y is down
    const c = a + L * Math.cos(ang), d = b + L * Math.sin(ang);
    g.strokeStyle = color; g.fillStyle = color; g.lineWidth = 2; g.setLineDash([]);
    g.beginPath(); g.moveTo(a, b); g.lineTo(c, d); g.stroke();
    g.beginPath(); g.moveTo(c, d);
    g.lineTo(c - 8 * Math.cos(ang - 0.45), d - 8 * Math.sin(ang - 0.45));
    g.lineTo(c - 8 * Math.cos(ang + 0.45), d - 8 * Math.sin(ang + 0.45));
    g.closePath(); g.fill();
    g.beginPath(); g.arc(a, b, 4, 0, 2 * Math.PI); g.stroke();
  }
  function drawDrag(g) {
    const d = S.drag;
    const pose = dragPose(d);
    drawArrow(g, pose, "#111");
    g.save(); g.globalAlpha = 0.6; g.setLineDash([3, 3]);
    cartPath(g, pose); g.strokeStyle = "#111"; g.lineWidth = 1; g.stroke(); g.restore();
    const [px, py] = toScreen(pose[0], pose[1]);
    g.fillStyle = "#111"; g.font = "12px system-ui";
    g.fillText(`${$("#mode-select").value} ${fmt(pose[0])}, ${fmt(pose[1])}, ${fmt(pose[2])} rad`, px + 12, py + 18);
  }

  // ------------------------------------------------------------------ interaction
  function eventPos(ev) {
    const r = mapCanvas.getBoundingClientRect();
    return [ev.clientX - r.left, ev.clientY - r.top];
  }
  function pickRobot(px, py) {
    let best = null, bestD = PICK_RADIUS_PX;
    for (const r of S.robots.values()) {
      if (!r.pose) continue;
      const [sx, sy] = toScreen(r.pose[0], r.pose[1]);
      const d = Math.hypot(sx - px, sy - py);
      if (d < bestD) { best = r.id; bestD = d; }
    }
    return best;
  }
  function dragPose(d) {
    const [x, y] = toWorld(d.x0, d.y0);
    let theta;
    if (Math.hypot(d.x1 - d.x0, d.y1 - d.y0) >= DRAG_MIN_PX) theta = Math.atan2(-(d.y1 - d.y0), d.x1 - d.x0);
    else { const r = S.robots.get(S.selected); theta = r && r.pose ? r.pose[2] : 0; }
    return [x, y, wrap(theta)];
  }
  let pan = null; // shift + drag or middle button: move the view
  mapCanvas.addEventListener("pointerdown", (ev) => {
    if (ev.button === 1 || (ev.button === 0 && ev.shiftKey)) {
      ev.preventDefault();
      pan = { x: ev.clientX, y: ev.clientY };
      mapCanvas.setPointerCapture(ev.pointerId);
      return;
    }
    if (ev.button !== 0) return;
    const [px, py] = eventPos(ev);
    const hit = pickRobot(px, py);
    if (hit) { select(hit); return; }
    S.drag = { x0: px, y0: py, x1: px, y1: py };
    mapCanvas.setPointerCapture(ev.pointerId);
  });
  mapCanvas.addEventListener("pointermove", (ev) => {
    if (pan) {
      S.view.cx -= (ev.clientX - pan.x) / S.view.scale;
      S.view.cy += (ev.clientY - pan.y) / S.view.scale;
      pan = { x: ev.clientX, y: ev.clientY }; S.userView = true;
      return;
    }
    if (!S.drag) return;
    [S.drag.x1, S.drag.y1] = eventPos(ev);
  });
  mapCanvas.addEventListener("pointerup", (ev) => {
    if (pan) { pan = null; return; }
    if (!S.drag) return;
    [S.drag.x1, S.drag.y1] = eventPos(ev);
    const pose = dragPose(S.drag);
    S.drag = null;
    sendGoal(S.selected, pose, $("#mode-select").value);
  });
  mapCanvas.addEventListener("pointercancel", () => { S.drag = null; pan = null; });
  mapCanvas.addEventListener("keydown", (ev) => { if (ev.key === "Escape") S.drag = null; });
  mapCanvas.addEventListener("wheel", (ev) => {
    ev.preventDefault();
    const [px, py] = eventPos(ev);
    const [wx, wy] = toWorld(px, py);
    const k = Math.exp(-ev.deltaY * 0.0015);
    S.view.scale = Math.min(2000, Math.max(2, S.view.scale * k));
    const [nx, ny] = toWorld(px, py);
    S.view.cx += wx - nx; S.view.cy += wy - ny; S.userView = true;
  }, { passive: false });
  $("#fit").addEventListener("click", () => { S.userView = false; fitView(); });
  $("#traffic-toggle").addEventListener("change", (e) => { S.showTraffic = e.target.checked; });
  async function sendGoal(robot, pose, mode) {
    if (!robot) { say("no robot selected: pick one in the list or click a cart", true); return; }
    const body = { pose, mode };
    if (mode === "path") { // planning options: path goals only (the service refuses them for park and point)
      body.reversing = $("#reverse-select").value;
      body.timing = $("#timing-select").value;
    }
    say(`sending ${mode} goal to ${robot}: (${fmt(pose[0])}, ${fmt(pose[1])}, ${fmt(pose[2])})…`);
    try {
      const g = await api("POST", `/v1/robots/${encodeURIComponent(robot)}/goals`, body);
      say(`goal ${shortId(g.id)} ${g.state} for ${robot}` +
        (g.trajectory && finite(g.trajectory.length) ? ` (${g.trajectory.length.toFixed(2)} m planned)` : ""));
      const r = S.robots.get(robot);
      if (r) r.current_goal = g.id;
      S.goals = [g, ...S.goals.filter((x) => x.id !== g.id)];
      renderGoals();
      loadTrajectory(g.id);
    } catch (e) {
      say(`goal refused: ${e.message}`, true);
      if (e.status === 401 || e.status === 403) setConn("auth", "token needed");
    }
  }
  async function cancelGoal(id) {
    try {
      const g = await api("DELETE", `/v1/goals/${encodeURIComponent(id)}`);
      say(`goal ${shortId(id)} ${g && g.state ? g.state : "canceled"}`);
      pollGoals();
    } catch (e) { say(`cancel failed: ${e.message}`, true); }
  }
  function select(id) {
    S.selected = id;
    renderRobots();
    ensureLive();
  }
  $("#robot-select").addEventListener("change", (ev) => select(ev.target.value));
  function planSelects() { // reversing and timing shape a planned path: path goals only
    for (const id of ["#reverse-select", "#timing-select"]) $(id).disabled = $("#mode-select").value !== "path";
  }
  $("#mode-select").addEventListener("change", (ev) => { localStorage.setItem(MODE_KEY, ev.target.value); planSelects(); });
  $("#robots tbody").addEventListener("click", (ev) => {
    const tr = ev.target.closest("tr[data-robot]");
    if (tr) select(tr.dataset.robot);
  });
  $("#goals tbody").addEventListener("click", (ev) => {
    const b = ev.target.closest("button[data-cancel]");
    if (b) { b.disabled = true; cancelGoal(b.dataset.cancel); }
  });
  $("#token-form").addEventListener("submit", (ev) => {
    ev.preventDefault();
    S.token = $("#token").value.trim();
    localStorage.setItem(TOKEN_KEY, S.token);
    say(S.token ? "token saved in this browser" : "token cleared");
    if (ws && ws.close) ws.close();
    wsFailed = false;
    for (const ctl of sseStreams.values()) ctl.abort();
    sseStreams.clear();
    refreshAll();
  });

  // ------------------------------------------------------------------ tables
  function renderRobots() {
    const tb = $("#robots tbody");
    const ids = [...S.robots.keys()].sort();
    const sel = $("#robot-select");
    const opts = ids.join("\n");
    if (sel.dataset.opts !== opts) {
      sel.replaceChildren(...ids.map((id) => el("option", { value: id }, id)));
      sel.dataset.opts = opts;
    }
    if (S.selected) sel.value = S.selected;
    for (const n of document.querySelectorAll(".sel-name")) n.textContent = S.selected || "–";
    const rows = ids.map((id) => {
      const r = S.robots.get(id);
      const p = r.pose || [NaN, NaN, NaN];
      const status = r.online ? "online" : "offline";
      return el("tr", { dataset: { robot: id }, class: id === S.selected ? "selected" : "" },
        el("td", {}, el("span", { class: "swatch", style: { background: colorOf(id) } }), id),
        el("td", {}, el("span", { class: "state", dataset: { state: status } }, status)),
        el("td", { class: "num pose-x" }, fmt(p[0], 3)),
        el("td", { class: "num pose-y" }, fmt(p[1], 3)),
        el("td", { class: "num pose-theta" }, fmt(p[2], 3)),
        el("td", {}, waitingOf(id)
          ? el("span", { class: "state", dataset: { state: "waiting" }, title: waitingOf(id).detail || "" },
            `${shortId(waitingOf(id).goal_id)} waiting`)
          : r.current_goal ? `${shortId(r.current_goal)} ${r.goal_state || ""}` : "–"));
    });
    tb.replaceChildren(...rows);
  }
  function renderGoals() {
    const tb = $("#goals tbody");
    if (!S.goals.length) {
      tb.replaceChildren(el("tr", {}, el("td", { colspan: "7", class: "empty" }, "no goals yet")));
      return;
    }
    tb.replaceChildren(...S.goals.map((g) => {
      const p = g.state === "succeeded" ? "100%"
        : g.progress && finite(g.progress.fraction) ? `${Math.round(100 * g.progress.fraction)}%` : "–";
      const active = ACTIVE_STATES.has(g.state);
      return el("tr", { dataset: { goal: g.id, state: g.state } },
        el("td", { title: g.id }, shortId(g.id)),
        el("td", {}, g.robot || "–"),
        el("td", {}, g.mode || "–"),
        el("td", {}, el("span", { class: "state", dataset: { state: g.state } }, g.state)),
        el("td", { title: g.detail || "" }, g.reason || "–"),
        el("td", { class: "num" }, p),
        el("td", {}, active ? el("button", { type: "button", dataset: { cancel: g.id } }, "cancel") : ""));
    }));
  }
  function refreshLivePose() { // keep the pose cells live between two polls
    for (const tr of document.querySelectorAll("#robots tbody tr[data-robot]")) {
      const r = S.robots.get(tr.dataset.robot);
      if (!r || !r.pose) continue;
      tr.querySelector(".pose-x").textContent = fmt(r.pose[0], 3);
      tr.querySelector(".pose-y").textContent = fmt(r.pose[1], 3);
      tr.querySelector(".pose-theta").textContent = fmt(r.pose[2], 3);
    }
  }

  // ------------------------------------------------------------------ plots
  function drawPlot(canvas, series, unitsLabel) {
    const { w, h, dpr } = canvasSize(canvas);
    const g = canvas.getContext("2d");
    g.setTransform(dpr, 0, 0, dpr, 0, 0);
    g.clearRect(0, 0, w, h);
    const hist = S.history.get(S.selected) || [];
    const L = 46, R = 8, T = 18, B = 18;
    const tEnd = hist.length ? hist[hist.length - 1].t : Date.now() / 1000;
    const t0 = tEnd - HISTORY_SPAN;
    let lo = Infinity, hi = -Infinity;
    for (const p of hist) for (const s of series) { const v = p[s.key]; if (finite(v)) { lo = Math.min(lo, v); hi = Math.max(hi, v); } }
    if (!finite(lo)) { lo = -1; hi = 1; }
    const pad = Math.max(1e-3, 0.1 * (hi - lo)); lo -= pad; hi += pad;
    const X = (t) => L + (t - t0) / HISTORY_SPAN * (w - L - R);
    const Y = (v) => T + (hi - v) / (hi - lo) * (h - T - B);
    g.strokeStyle = "#dde1e6"; g.lineWidth = 1; g.setLineDash([]);
    g.strokeRect(L, T, w - L - R, h - T - B);
    g.fillStyle = "#6b7480"; g.font = "10px system-ui";
    g.fillText(hi.toPrecision(3), 2, T + 8); g.fillText(lo.toPrecision(3), 2, h - B);
    if (lo < 0 && hi > 0) {
      g.strokeStyle = "#c4cad2"; g.beginPath(); g.moveTo(L, Y(0)); g.lineTo(w - R, Y(0)); g.stroke();
      g.fillText("0", L - 10, Y(0) + 3);
    }
    g.fillText(`-${HISTORY_SPAN} s`, L, h - 4); g.fillText("now", w - R - 20, h - 4);
    g.fillText(unitsLabel, L + 4, T - 5);
    let lx = L + 140;
    for (const s of series) {
      g.strokeStyle = s.color; g.lineWidth = 1.6; g.beginPath();
      let pen = false;
      for (const p of hist) {
        const v = p[s.key];
        if (!finite(v)) { pen = false; continue; }
        const x = X(p.t), y = Y(v);
        pen ? g.lineTo(x, y) : g.moveTo(x, y); pen = true;
      }
      g.stroke();
      g.fillStyle = s.color; g.fillRect(lx, T - 11, 10, 3); g.fillText(s.label, lx + 13, T - 6); lx += 70;
    }
  }
  function drawPlots() {
    drawPlot(errCanvas, [
      { key: "ex", label: "e_x [m]", color: "#2b6cb0" },
      { key: "ey", label: "e_y [m]", color: "#c05621" },
      { key: "eth", label: "e_θ [rad]", color: "#2f855a" },
    ], "error");
    drawPlot(spdCanvas, [
      { key: "v", label: "v [m/s]", color: "#805ad5" },
      { key: "w", label: "ω [rad/s]", color: "#b83280" },
    ], "command");
  }

  // ------------------------------------------------------------------ main loop
  let lastPoseRefresh = 0;
  // Redraw at a bounded rate: the data changes at 10-20 Hz, so 60 fps would only burn CPU.
  let lastMapDraw = -Infinity, lastPlotDraw = -Infinity;
  function frame(ts) {
    try {
      if (ts - lastMapDraw >= MAP_FRAME_MS || S.drag) {
        if (!S.userView && S.view) fitViewIfNeeded();
        drawMap();
        lastMapDraw = ts;
      }
      if (ts - lastPlotDraw >= PLOT_FRAME_MS) { drawPlots(); lastPlotDraw = ts; }
      if (ts - lastPoseRefresh > 200) { refreshLivePose(); lastPoseRefresh = ts; }
    } catch (e) {
      say("drawing failed: " + e.message, true);
    }
    requestAnimationFrame(frame);
  }
  function fitViewIfNeeded() { // keep every cart in view until the user zooms
    for (const r of S.robots.values()) {
      if (!r.pose) continue;
      const [px, py] = toScreen(r.pose[0], r.pose[1]);
      const { w, h } = canvasSize(mapCanvas);
      if (px < 10 || py < 10 || px > w - 10 || py > h - 10) { fitView(); return; }
    }
  }
  function refreshAll() { pollMap().then(pollRobots).then(pollGoals).then(pollTraffic); }

  function init() {
    const params = new URLSearchParams(location.search);
    const frag = new URLSearchParams(location.hash.replace(/^#/, ""));
    // A link printed by `make run` carries the token in the fragment (#token=...), which a browser never
    // sends to the server, so it reaches no log; keep it in this browser and drop it from the address bar.
    // (?token= in the query is honoured the same way, for older links.)
    for (const src of [frag, params]) {
      if (src.has("token")) { localStorage.setItem(TOKEN_KEY, src.get("token")); src.delete("token"); }
    }
    if (location.hash.includes("token=") || params.toString() !== location.search.replace(/^\?/, "")) {
      const q = params.toString(), f = frag.toString();
      history.replaceState(null, "", location.pathname + (q ? "?" + q : "") + (f ? "#" + f : ""));
    }
    S.token = localStorage.getItem(TOKEN_KEY) || "";
    $("#token").value = S.token;
    const mode = localStorage.getItem(MODE_KEY);
    if (mode) $("#mode-select").value = mode;
    planSelects();
    liveBadge();
    refreshAll();
    setInterval(pollRobots, ROBOTS_PERIOD);
    setInterval(pollGoals, GOALS_PERIOD);
    setInterval(pollMap, MAP_PERIOD);
    setInterval(pollTraffic, TRAFFIC_PERIOD);
    new ResizeObserver(() => { if (!S.userView) fitView(); }).observe(mapCanvas);
    requestAnimationFrame(frame);
  }
  init();
})();
