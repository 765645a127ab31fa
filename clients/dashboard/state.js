// Shared by every module of the dashboard: the page's state, the constants more than one module uses,
// and small helpers (formatting, DOM building, the status line).  No imports: evaluated first.

export const TOKEN_KEY = "refcart.token";
export const MODE_KEY = "refcart.mode";
export const HISTORY_SPAN = 30; // [s] shown on the plots
export const ACTIVE_STATES = new Set(["accepted", "executing", "parking"]);
const COLORS = ["#2b6cb0", "#c05621", "#2f855a", "#805ad5", "#b83280", "#2c7a7b", "#975a16", "#4a5568"];

// ------------------------------------------------------------------ state
export const S = {
  token: "",
  map: null, // {format, version, bounds, obstacles, footprint}
  robots: new Map(), // id -> robot record from GET /v1/robots merged with live data
  live: new Map(), // id -> last telemetry {t, pose, reference, error, cmd, state, goal_id, progress}
  history: new Map(), // id -> [{t, ex, ey, eth, v, w}]
  goals: [],
  traffic: { reservations: [], waiting: [], offset: 0, waitfor: null }, // GET /v1/traffic; offset [s] service - page clock
  showTraffic: true,
  drawnTraffic: { reservations: [], moving: [], waiting: [], edges: [] }, // robots drawn at the last frame (tests)
  trajectories: new Map(), // goal id -> {x, y, v, cusps} | "pending" | "none"
  selected: null,
  fleet: "", // ids of the robots listed, to refit the view when they change
  view: null, // {cx, cy, scale} world centre [m] and [px/m]
  userView: false,
  drag: null,
  vias: [], // [x, y] [m] position-only vias of the next path goal (shift-click), in order
  conn: "connecting",
  liveMode: "off",
  messages: 0, // live messages received
  apiErrors: 0,
};
window.refcart = S; // read-only window into the state, for people debugging in the console

export const $ = (sel) => document.querySelector(sel);
export const mapCanvas = $("#map");

// ------------------------------------------------------------------ small helpers
export const finite = (v) => typeof v === "number" && Number.isFinite(v);
export const wrap = (a) => { const t = Math.atan2(Math.sin(a), Math.cos(a)); return t <= -Math.PI ? Math.PI : t; };
export const fmt = (v, d = 2) => (finite(v) ? v.toFixed(d) : "–");
export const shortId = (id) => (id ? String(id).slice(0, 8) : "–");
export const colorOf = (id) => {
  const ids = [...S.robots.keys()].sort();
  const i = ids.indexOf(id);
  return COLORS[(i < 0 ? 0 : i) % COLORS.length];
};
export function el(tag, attrs = {}, ...children) {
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
export function triple(p) {
  if (Array.isArray(p) && p.length >= 3 && p.slice(0, 3).every(finite)) return [p[0], p[1], p[2]];
  if (p && finite(p.x) && finite(p.y) && finite(p.theta)) return [p.x, p.y, p.theta];
  return null;
}
export function say(text, isError = false) {
  const m = $("#message");
  m.textContent = text;
  m.classList.toggle("error", isError);
}
export const waitingOf = (id) => S.traffic.waiting.find((w) => w.robot === id) || null;
