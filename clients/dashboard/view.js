// The map's view: world [m] <-> CSS pixels of the map canvas, and fitting the view to what must be seen.
import { ACTIVE_STATES, S, mapCanvas, triple } from "./state.js";

const DEFAULT_BOUNDS = [-5, -5, 5, 5]; // [m] shown before anything is known
const FREE_SPACE_MARGIN = 2.0; // [m] around carts and goals when no map is loaded

export function canvasSize(c) {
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
export function fitView() {
  const { w, h } = canvasSize(mapCanvas);
  const b = worldBounds();
  const scale = 0.94 * Math.min(w / Math.max(b[2] - b[0], 0.1), h / Math.max(b[3] - b[1], 0.1));
  S.view = { cx: (b[0] + b[2]) / 2, cy: (b[1] + b[3]) / 2, scale };
}
// World [m] -> CSS pixels of the map canvas (y up on the map).
export function toScreen(x, y) {
  const { w, h } = canvasSize(mapCanvas);
  const v = S.view;
  return [w / 2 + (x - v.cx) * v.scale, h / 2 - (y - v.cy) * v.scale];
}
export function toWorld(px, py) {
  const { w, h } = canvasSize(mapCanvas);
  const v = S.view;
  return [v.cx + (px - w / 2) / v.scale, v.cy - (py - h / 2) / v.scale];
}
S.toScreen = toScreen; S.toWorld = toWorld;
export function fitViewIfNeeded() { // keep every cart in view until the user zooms
  for (const r of S.robots.values()) {
    if (!r.pose) continue;
    const [px, py] = toScreen(r.pose[0], r.pose[1]);
    const { w, h } = canvasSize(mapCanvas);
    if (px < 10 || py < 10 || px > w - 10 || py > h - 10) { fitView(); return; }
  }
}
