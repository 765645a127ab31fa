// Polling the REST API: the robots, the goals, the map (with its footprint and occupancy image) and
// the traffic schedule, each on its own period (set in app.js).
import { api, apiFailed, setConn } from "./api.js";
import { ensureLive } from "./live.js";
import { S, finite, say, triple } from "./state.js";
import { renderGoals, renderRobots } from "./tables.js";
import { loadTrajectory } from "./trajectories.js";
import { fitView } from "./view.js";

export async function pollRobots() {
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
export async function pollGoals() {
  try {
    const data = await api("GET", "/v1/goals?limit=50");
    S.goals = Array.isArray(data) ? data : (data.items || []);
    renderGoals();
    for (const r of S.robots.values()) if (r.current_goal) loadTrajectory(r.current_goal);
  } catch (e) { apiFailed(e); }
}
export async function pollMap() {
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
export async function pollTraffic() {
  try {
    const t = await api("GET", "/v1/traffic");
    const now = Date.now() / 1000;
    S.traffic = { reservations: Array.isArray(t.reservations) ? t.reservations : [],
      waiting: Array.isArray(t.waiting) ? t.waiting : [], offset: finite(t.time) ? t.time - now : 0,
      waitfor: t.waitfor && typeof t.waitfor === "object" ? t.waitfor : null };
  } catch (e) { apiFailed(e); }
}
