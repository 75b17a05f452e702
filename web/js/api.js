// Thin client of the doorkit REST API. Every call resolves to {ok, status, body, reason}; a 4xx/5xx
// answer's reason is the API's `detail` (which names the field), shown to the user as is.

const TOKEN_KEY = "doorkit.token";

export function getToken() {
  return localStorage.getItem(TOKEN_KEY) || "";
}

export function setToken(token) {
  if (token) localStorage.setItem(TOKEN_KEY, token);
  else localStorage.removeItem(TOKEN_KEY);
}

function reasonOf(status, body, text) {
  if (body && typeof body === "object") {
    const d = body.detail;
    if (typeof d === "string") return body.field && !d.includes(body.field) ? `${body.field}: ${d}` : d;
    if (Array.isArray(d)) // FastAPI's own 422 list
      return d.map((e) => `${(e.loc || []).filter((x) => x !== "body").join(".")}: ${e.msg}`).join("; ");
    if (d) return JSON.stringify(d);
  }
  return text || `HTTP ${status}`;
}

export async function request(method, path, { json, form, ifMatch, raw } = {}) {
  const headers = {};
  const token = getToken();
  if (token) headers.Authorization = `Bearer ${token}`;
  if (ifMatch !== undefined && ifMatch !== null) headers["If-Match"] = String(ifMatch);
  let body;
  if (json !== undefined) {
    headers["Content-Type"] = "application/json";
    body = JSON.stringify(json);
  } else if (form !== undefined) body = form;
  let response;
  try {
    response = await fetch(path, { method, headers, body });
  } catch (err) {
    return { ok: false, status: 0, body: null, reason: `API unreachable: ${err.message}` };
  }
  if (raw) return { ok: response.ok, status: response.status, body: response, reason: response.ok ? "" : `HTTP ${response.status}` };
  const text = await response.text();
  let parsed = null;
  try { parsed = text ? JSON.parse(text) : null; } catch { parsed = null; }
  return { ok: response.ok, status: response.status, body: parsed, reason: response.ok ? "" : reasonOf(response.status, parsed, text) };
}

/** POST a FormData with upload progress (fetch has none for request bodies): onProgress(loaded, total)
 * as the bytes go out. Resolves like request(). */
export function upload(path, form, onProgress) {
  return new Promise((resolve) => {
    const xhr = new XMLHttpRequest();
    xhr.open("POST", path);
    const token = getToken();
    if (token) xhr.setRequestHeader("Authorization", `Bearer ${token}`);
    xhr.upload.addEventListener("progress", (e) => { if (onProgress) onProgress(e.loaded, e.lengthComputable ? e.total : null); });
    xhr.addEventListener("load", () => {
      let parsed = null;
      try { parsed = xhr.responseText ? JSON.parse(xhr.responseText) : null; } catch { parsed = null; }
      const ok = xhr.status >= 200 && xhr.status < 300;
      resolve({ ok, status: xhr.status, body: parsed, reason: ok ? "" : reasonOf(xhr.status, parsed, xhr.responseText) });
    });
    // a refusal before the body is read (413 over the size limit) may close the connection mid-upload
    xhr.addEventListener("error", () => resolve({ ok: false, status: 0, body: null, reason: "the upload was cut off (connection closed by the server)" }));
    xhr.send(form);
  });
}

export const api = {
  health: () => request("GET", "/api/health"),
  maps: () => request("GET", "/api/maps"),
  map: (id) => request("GET", `/api/maps/${id}`),
  importMap: (form) => request("POST", "/api/maps", { form }),
  doors: (mapId) => request("GET", mapId == null ? "/api/doors" : `/api/doors?map_id=${mapId}`),
  door: (id) => request("GET", `/api/doors/${id}`),
  createDoor: (mapId, spec) => request("POST", "/api/doors", { json: { map_id: mapId, spec } }),
  updateDoor: (id, spec, version) => request("PATCH", `/api/doors/${id}`, { json: { spec }, ifMatch: version }),
  deleteDoor: (id, version) => request("DELETE", `/api/doors/${id}`, { ifMatch: version }),
  buildPlan: (doorId, body) => request("POST", `/api/doors/${doorId}/plans`, { json: body }),
  focusDoor: (doorId, fromXY) => request("POST", `/api/doors/${doorId}/focus`, { json: fromXY ? { from_xy: fromXY } : {} }),
  planCursor: (planId, t) => request("POST", `/api/plans/${planId}/cursor`, { json: { t_s: t } }),
  plans: (doorId) => request("GET", `/api/plans?door_id=${doorId}`),
  plan: (id) => request("GET", `/api/plans/${id}`),
  runTrial: (planId, body) => request("POST", `/api/plans/${planId}/trials`, { json: body }),
  trials: (planId) => request("GET", `/api/trials?plan_id=${planId}`),
  trial: (id) => request("GET", `/api/trials/${id}`),
  cancelTrial: (id) => request("POST", `/api/trials/${id}/cancel`),
  replayTrial: (id) => request("POST", `/api/trials/${id}/replay`),
  trialFrames: (id) => request("GET", `/api/trials/${id}/frames`),
  captures: () => request("GET", "/api/captures"),
  capture: (id) => request("GET", `/api/captures/${id}`),
  detect: (doorId, body) => request("POST", `/api/doors/${doorId}/detect`, { json: body }),
  detectWithoutMap: (captureId, body) => request("POST", `/api/captures/${captureId}/detect`, { json: body }),
  detections: (doorId) => request("GET", doorId == null ? "/api/detections" : `/api/detections?door_id=${doorId}`),
  doorlessDetections: (captureId) => request("GET", `/api/detections?capture_id=${captureId}&has_door=false`),
  detection: (id) => request("GET", `/api/detections/${id}`),
  // doorId: the door to write a detection made without a map into (the API refuses one without it)
  applyDetection: (id, target, version, doorId) => request("POST", `/api/detections/${id}/apply`,
    { json: doorId == null ? { target } : { target, door_id: doorId }, ifMatch: version }),
  robots: () => request("GET", "/api/robots"),
  robotLatest: (id) => request("GET", `/api/robots/${id}/latest`),
  keepLiveFrame: (id) => request("POST", `/api/robots/${id}/captures`, { json: {} }),
};
