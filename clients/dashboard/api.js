// REST: one call to the /v1 API with the bearer token, its errors, and the connection badge.
import { $, S, say } from "./state.js";

export class ApiError extends Error {
  constructor(status, code, detail, field) {
    super(`${status ? "HTTP " + status + " " : ""}${code ? code + ": " : ""}${field ? field + ": " : ""}${detail}`);
    this.status = status; this.code = code; this.field = field;
  }
}
export function headers(extra = {}) {
  const h = { Accept: "application/json", ...extra };
  if (S.token) h.Authorization = "Bearer " + S.token;
  return h;
}
export async function api(method, path, body) {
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
export function setConn(state, text) {
  S.conn = state;
  const b = $("#conn");
  b.dataset.state = state;
  b.textContent = text;
}
export function apiFailed(e) {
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
