// The REST API as the page calls it: JSON in and out, every failure an ApiError that carries the
// contract's error body ({"error": {"code", "message"}}), its HTTP status and Retry-After.

export class ApiError extends Error {
  constructor(status, code, message, retryAfter = null) {
    super(message);
    this.status = status;
    this.code = code;
    this.retryAfter = retryAfter;
  }
}

let token = "";

/** Bearer token for servers started with --auth-token-file ("" sends none). */
export function setToken(value) {
  token = value.trim();
}

/** One call; resolves to the decoded JSON (null for 204), rejects with an ApiError. */
export async function call(method, path, body) {
  const headers = { Accept: "application/json" };
  if (body !== undefined) headers["Content-Type"] = "application/json";
  if (token) headers.Authorization = `Bearer ${token}`;
  let res;
  try {
    res = await fetch(path, { method, headers, body: body === undefined ? undefined : JSON.stringify(body) });
  } catch (e) {
    throw new ApiError(0, "network", `cannot reach the server (${e.message})`);
  }
  if (res.status === 204) return null;
  const text = await res.text();
  let json = null;
  try {
    json = JSON.parse(text);
  } catch {
    json = null;
  }
  if (!res.ok) {
    const err = json && json.error;
    const message = err && err.message ? err.message : text.slice(0, 300) || res.statusText;
    throw new ApiError(res.status, err && err.code ? err.code : "http_error", message, res.headers.get("Retry-After"));
  }
  if (json === null) throw new ApiError(res.status, "bad_response", `${method} ${path}: the answer is not JSON`);
  return json;
}
