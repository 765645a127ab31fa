// The live plots of the selected robot: its tracking error and its speed commands over the last
// HISTORY_SPAN seconds (the history the live telemetry fills).
import { $, HISTORY_SPAN, S, finite } from "./state.js";
import { canvasSize } from "./view.js";

const errCanvas = $("#plot-error");
const spdCanvas = $("#plot-speed");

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
export function drawPlots() {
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
