// The map: grid, map bounds and obstacles (or the ROS occupancy image), the other carts' reservations
// (GET /v1/traffic), each cart's planned path (forward solid, reverse dashed, cusps), its goal, the
// reference cart as a ghost, the carts themselves, waiting carts, and the goal being dragged.
import { dragPose } from "./goal.js";
import { $, ACTIVE_STATES, S, colorOf, finite, fmt, mapCanvas, triple } from "./state.js";
import { canvasSize, fitView, toScreen, toWorld } from "./view.js";

// Footprint [m] in the cart frame (x forward from the mid-axle point M) when the map gives none:
// the planner's default circle would hide the heading, so a cart-like rectangle is drawn.
const DEFAULT_FOOTPRINT = [[-0.15, -0.2], [0.3, -0.2], [0.3, 0.2], [-0.15, 0.2]];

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
  const drawn = [], edges = [];
  const cycles = ((S.traffic.waitfor || {}).cycles || []).flatMap((c) => c.members || []);
  for (const w of S.traffic.waiting) {
    const r = S.robots.get(w.robot);
    if (!r || !r.pose) continue;
    const [px, py] = toScreen(r.pose[0], r.pose[1]);
    for (const b of w.blocking || []) { // the wait-for edge: an arrow-less dotted line to the blocker (red: a deadlock)
      const o = S.robots.get(b);
      if (!o || !o.pose) continue;
      const [qx, qy] = toScreen(o.pose[0], o.pose[1]);
      g.save(); g.strokeStyle = cycles.includes(w.robot) ? "#c0392b" : "#d08c00"; g.lineWidth = 1.5;
      g.setLineDash([2, 4]); g.beginPath(); g.moveTo(px, py); g.lineTo(qx, qy); g.stroke(); g.restore();
      edges.push(`${w.robot}>${b}`);
    }
    g.save(); g.strokeStyle = "#d08c00"; g.lineWidth = 2.5; g.setLineDash([6, 4]);
    g.beginPath(); g.arc(px, py, Math.max(14, 0.45 * S.view.scale), 0, 2 * Math.PI); g.stroke();
    g.fillStyle = "#8a5a00"; g.font = "bold 12px system-ui";
    const by = (w.blocking || []).length ? ` for ${w.blocking.join(", ")}` : "";
    g.fillText(`waiting${by}`, px + 10, py + 22);
    g.restore();
    drawn.push(w.robot);
  }
  S.drawnTraffic.waiting = drawn;
  S.drawnTraffic.edges = edges;
}
export function drawMap() {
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
  drawVias(g);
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
function drawVias(g) { // the vias of the next path goal: numbered rings, joined in order
  if (!S.vias.length) return;
  g.save(); g.strokeStyle = "#7b2cbf"; g.fillStyle = "#7b2cbf"; g.lineWidth = 1.5;
  g.setLineDash([4, 3]); g.beginPath();
  S.vias.forEach(([x, y], k) => { const [a, b] = toScreen(x, y); if (k) g.lineTo(a, b); else g.moveTo(a, b); });
  g.stroke(); g.setLineDash([]); g.font = "11px system-ui";
  S.vias.forEach(([x, y], k) => {
    const [a, b] = toScreen(x, y);
    g.beginPath(); g.arc(a, b, 6, 0, 2 * Math.PI); g.stroke();
    g.fillText(String(k + 1), a + 8, b - 6);
  });
  g.restore();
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
