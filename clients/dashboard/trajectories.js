// The planned paths drawn on the map: the sampled reference of a path goal (GET /v1/goals/{id}/trajectory)
// and where it reverses direction.
import { apiFailed, api } from "./api.js";
import { S } from "./state.js";

// Only planned paths have samples (GET .../trajectory answers 404 NO_TRAJECTORY for park and point).
export async function loadTrajectory(goalId) {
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
