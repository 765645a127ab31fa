// The goal form and the map's pointer: drag to send a goal (press: position, release: heading), click a
// cart to select it, shift-click to add a via to the next path goal (Esc clears them), wheel to zoom,
// shift-drag to pan; the toolbar's selects, the tables' clicks (select a robot, cancel a goal).
import { api, setConn } from "./api.js";
import { ensureLive } from "./live.js";
import { pollGoals } from "./poll.js";
import { $, MODE_KEY, S, finite, fmt, mapCanvas, say, shortId, wrap } from "./state.js";
import { renderGoals, renderRobots } from "./tables.js";
import { loadTrajectory } from "./trajectories.js";
import { fitView, toScreen, toWorld } from "./view.js";

const DRAG_MIN_PX = 8; // below this a click keeps the robot's current heading
const PICK_RADIUS_PX = 14; // a press this close to a cart selects it instead of starting a goal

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
export function dragPose(d) {
  const [x, y] = toWorld(d.x0, d.y0);
  let theta;
  if (Math.hypot(d.x1 - d.x0, d.y1 - d.y0) >= DRAG_MIN_PX) theta = Math.atan2(-(d.y1 - d.y0), d.x1 - d.x0);
  else { const r = S.robots.get(S.selected); theta = r && r.pose ? r.pose[2] : 0; }
  return [x, y, wrap(theta)];
}
let pan = null; // shift + drag or middle button: move the view (a shift-click that does not move: a via)
function viasSay() {
  const n = S.vias.length;
  say(n ? `${n} via${n > 1 ? "s" : ""} for the next path goal (Esc clears): ` +
    S.vias.map((v) => `(${fmt(v[0])}, ${fmt(v[1])})`).join(" → ") : "vias cleared");
}
mapCanvas.addEventListener("pointerdown", (ev) => {
  if (ev.button === 1 || (ev.button === 0 && ev.shiftKey)) {
    ev.preventDefault();
    const [px, py] = eventPos(ev);
    pan = { x: ev.clientX, y: ev.clientY, x0: ev.clientX, y0: ev.clientY, px, py, via: ev.button === 0 };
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
    pan.x = ev.clientX; pan.y = ev.clientY; S.userView = true;
    return;
  }
  if (!S.drag) return;
  [S.drag.x1, S.drag.y1] = eventPos(ev);
});
mapCanvas.addEventListener("pointerup", (ev) => {
  if (pan) {
    const still = Math.hypot(ev.clientX - pan.x0, ev.clientY - pan.y0) < DRAG_MIN_PX;
    if (pan.via && still) { S.vias.push(toWorld(pan.px, pan.py)); viasSay(); }
    pan = null;
    return;
  }
  if (!S.drag) return;
  [S.drag.x1, S.drag.y1] = eventPos(ev);
  const pose = dragPose(S.drag);
  S.drag = null;
  sendGoal(S.selected, pose, $("#mode-select").value);
});
mapCanvas.addEventListener("pointercancel", () => { S.drag = null; pan = null; });
mapCanvas.addEventListener("keydown", (ev) => {
  if (ev.key !== "Escape") return;
  if (S.drag) { S.drag = null; return; }
  if (S.vias.length) { S.vias = []; viasSay(); }
});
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
    if (S.vias.length) body.via = S.vias.map((v) => [v[0], v[1]]); // position only, in order
  } else if (S.vias.length) {
    say(`vias apply to path goals only: ${S.vias.length} kept for the next one (Esc clears)`, true);
    return;
  }
  say(`sending ${mode} goal to ${robot}: (${fmt(pose[0])}, ${fmt(pose[1])}, ${fmt(pose[2])})…`);
  try {
    const g = await api("POST", `/v1/robots/${encodeURIComponent(robot)}/goals`, body);
    const vias = g.trajectory && Array.isArray(g.trajectory.via) ? g.trajectory.via.length : 0;
    say(`goal ${shortId(g.id)} ${g.state} for ${robot}` +
      (g.trajectory && finite(g.trajectory.length) ? ` (${g.trajectory.length.toFixed(2)} m planned` +
        (vias ? ` through ${vias} via${vias > 1 ? "s" : ""})` : ")") : ""));
    if (body.via) S.vias = []; // used: the next goal starts with none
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
    const pending = g && g.cancel_pending ? " (stop not confirmed by its tracker yet: cancel pending)" : "";
    say(`goal ${shortId(id)} ${g && g.state ? g.state : "canceled"}${pending}`, Boolean(pending));
    pollGoals();
  } catch (e) { say(`cancel failed: ${e.message}`, true); }
}
function select(id) {
  S.selected = id;
  renderRobots();
  ensureLive();
}
$("#robot-select").addEventListener("change", (ev) => select(ev.target.value));
export function planSelects() { // reversing and timing shape a planned path: path goals only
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
