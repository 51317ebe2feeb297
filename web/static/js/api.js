// The REST API under /api/v1: one fetch wrapper with a timeout, and errors that can be shown
// to the user as they are.

export const API = "/api/v1";
const REQUEST_TIMEOUT_MS = 8000;

/** Called on a 401: the session ended (signed out elsewhere, expired, account removed). */
let onSignedOut = null;

/** Sets what to do when a request finds the session ended (see session.js). */
export function whenSignedOut(handler) {
  onSignedOut = handler;
}

export class ApiError extends Error {
  constructor(code, message, field, status) {
    super(message);
    this.code = code;     // the server's error code, "network", or "http_<status>"
    this.field = field;   // the request field the server blames, if any
    this.status = status; // the HTTP status; 0 when no answer came
  }
}

/** fetch wrapper. It always resolves to parsed JSON or throws an ApiError whose message can be shown to the user. */
export async function api(method, path, body) {
  const ctrl = new AbortController();
  const timer = setTimeout(() => ctrl.abort(), REQUEST_TIMEOUT_MS);
  const opts = { method, headers: { Accept: "application/json" }, signal: ctrl.signal };
  // Every request that changes something says it is JSON, also without a body: the server
  // refuses any other, so that no other web site can send it.
  if (method !== "GET") opts.headers["Content-Type"] = "application/json";
  if (body !== undefined) opts.body = JSON.stringify(body);
  let res;
  try {
    res = await fetch(API + path, opts);
  } catch (e) {
    throw new ApiError("network", e.name === "AbortError"
      ? "The server did not answer in time. Check the connection and try again."
      : "Cannot reach the sixthfinger server. Check that it is running and that this computer is on its network.", null, 0);
  } finally {
    clearTimeout(timer);
  }
  const text = await res.text().catch(() => "");
  let data = null;
  try { data = text ? JSON.parse(text) : null; } catch { data = null; }
  if (!res.ok) {
    if (res.status === 401) onSignedOut?.();
    const err = data && data.error;
    throw new ApiError(err?.code ?? `http_${res.status}`,
      err?.message ?? `The server answered ${res.status} ${res.statusText}. Try again, or restart the server if it persists.`,
      err?.field ?? null, res.status);
  }
  return data;
}
