// The robot and goal tables (and the robot picker beside the map), rebuilt from the state.
import { $, ACTIVE_STATES, S, colorOf, el, finite, fmt, shortId, waitingOf } from "./state.js";

export function renderRobots() {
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
          `${shortId(waitingOf(id).goal_id)} waiting${(waitingOf(id).blocking || []).length
            ? " for " + waitingOf(id).blocking.join(", ") : ""}`)
        : r.current_goal ? `${shortId(r.current_goal)} ${r.goal_state || ""}` : "–"));
  });
  tb.replaceChildren(...rows);
}
export function renderGoals() {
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
export function refreshLivePose() { // keep the pose cells live between two polls
  for (const tr of document.querySelectorAll("#robots tbody tr[data-robot]")) {
    const r = S.robots.get(tr.dataset.robot);
    if (!r || !r.pose) continue;
    tr.querySelector(".pose-x").textContent = fmt(r.pose[0], 3);
    tr.querySelector(".pose-y").textContent = fmt(r.pose[1], 3);
    tr.querySelector(".pose-theta").textContent = fmt(r.pose[2], 3);
  }
}
