// refcart dashboard: a live map, goals by click-and-drag, the goal list and live plots.
// Plain browser JavaScript as ES modules (index.html loads this one with <script type="module">), no
// build step, no external resources.  Talks only to the public API: the /v1 REST routes and the live
// telemetry (live.js).  This module starts the page: the token, the polls, the redraw loop.
//   state.js  the page's state (window.refcart), shared constants and helpers
//   api.js  REST calls, errors, the connection badge      poll.js  the periodic GETs
//   trajectories.js  planned paths of path goals         live.js  WebSocket / SSE telemetry
//   view.js  world <-> screen, fitting the view           map.js  drawing the map
//   goal.js  the goal form, drag-to-goal, map pointer     tables.js  the robot and goal tables
//   plots.js  the tracking error and speed plots
import { planSelects } from "./goal.js";
import { liveBadge, restartLive } from "./live.js";
import { drawMap } from "./map.js";
import { drawPlots } from "./plots.js";
import { pollGoals, pollMap, pollRobots, pollTraffic } from "./poll.js";
import { $, MODE_KEY, S, TOKEN_KEY, mapCanvas, say } from "./state.js";
import { refreshLivePose } from "./tables.js";
import { fitView, fitViewIfNeeded } from "./view.js";

const ROBOTS_PERIOD = 1000; // [ms] GET /v1/robots
const GOALS_PERIOD = 1500; // [ms] GET /v1/goals
const MAP_PERIOD = 10000; // [ms] GET /v1/map (a new version is redrawn)
const TRAFFIC_PERIOD = 1000; // [ms] GET /v1/traffic (the other carts' reservations, waiting goals)
const MAP_FRAME_MS = 40; // [ms] map redraw period (25 fps; every frame while dragging)
const PLOT_FRAME_MS = 100; // [ms] plot redraw period

$("#token-form").addEventListener("submit", (ev) => {
  ev.preventDefault();
  S.token = $("#token").value.trim();
  localStorage.setItem(TOKEN_KEY, S.token);
  say(S.token ? "token saved in this browser" : "token cleared");
  restartLive();
  refreshAll();
});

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
