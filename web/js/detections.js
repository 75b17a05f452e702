// Detections tab: run detect on a capture against a door's prior, or without a map (no door, no prior:
// the learned detector boxes the handle); inspect one detection (RGB with the detector's box and the
// handle-cluster pixels, depth, estimate vs prior, per-stage timings); "Apply to door" writes the refined
// pose through the API (never silently: the user presses it; a detection made without a map goes into
// the door picked in the form).

import { api } from "./api.js";
import { escapeHtml } from "./editor.js";
import { badge, detectionOutcome, refusedOutcome, showOutcomeMsg } from "./outcome.js";
import { initUpload } from "./upload.js";
import { compareEstimate, invert4, projector, translation } from "./geometry.js";
import { drawGraspMarks, loadImage } from "./overlay.js";
import { doorById, fmt, on, recordingLink, refreshDoors, setMsg, state } from "./state.js";

const STAGES = ["select", "plane", "box", "points", "cluster", "refine", "fuse"];
const $ = (id) => document.getElementById(id);
let detection = null;

export function initDetections() {
  on("doors", () => renderDoorSelect());
  $("detect-form").addEventListener("submit", (e) => { e.preventDefault(); runDetect(); });
  $("detect-form").elements.door_id.addEventListener("change", () => { doorPicked = true; loadDetections(); });
  $("detect-form").elements.capture_id.addEventListener("change", (e) => { wantedCapture = e.target.value; pickNearestDoor(); showCaptureLink(); loadNoMapDetections(); });
  initUpload(selectCapture);
  $("detect-no-map").addEventListener("click", () => runDetectWithoutMap());
  $("apply-detection").addEventListener("click", () => applyDetection());
}

let captures = []; // CapturePublic, newest first
let doorPicked = false; // the user chose the Door: a capture's nearest door no longer replaces it
let wantedCapture = null; // the capture to keep selected across refreshes (picked, or just stored)

export async function refreshCaptures() {
  const r = await api.captures();
  const sel = $("detect-form").elements.capture_id;
  const keep = wantedCapture ?? sel.value;
  sel.replaceChildren();
  captures = r.ok ? r.body.slice().reverse() : [];
  for (const c of captures) sel.appendChild(new Option(`#${c.id} ${c.name} (${c.n_frames} fr, ${c.width}×${c.height})`, c.id));
  if (keep && captures.some((c) => String(c.id) === keep)) sel.value = keep;
  else pickNearestDoor();
  showCaptureLink();
  await loadNoMapDetections();
}

/** Select this capture (a new upload, a kept live frame), and the door it looks at. */
export async function selectCapture(id) {
  wantedCapture = String(id);
  await refreshCaptures();
  const sel = $("detect-form").elements.capture_id;
  sel.value = String(id);
  pickNearestDoor();
  showCaptureLink();
  await loadNoMapDetections();
}

/** The Door select follows the capture: the map door whose handle is nearest its camera (≤ 3 m), as the
 * live path picks a robot's door, until the user picks a door. */
function pickNearestDoor() {
  if (doorPicked) return;
  const id = Number($("detect-form").elements.capture_id.value);
  const cap = captures.find((c) => c.id === id);
  if (!cap || !cap.X_WC) return;
  const X = cap.X_WC[cap.X_WC.length - 1];
  const p_WC = [X[0][3], X[1][3], X[2][3]];
  let best = null, bestD = 3.0;
  for (const d of state.doors) {
    for (const h of d.spec.handles || []) {
      const p = translation(matmul4(d.spec.X_WD, h.X_DH));
      const dist = Math.hypot(p[0] - p_WC[0], p[1] - p_WC[1], p[2] - p_WC[2]);
      if (dist < bestD) { best = d; bestD = dist; }
    }
  }
  const sel = $("detect-form").elements.door_id;
  if (best && sel.value !== String(best.id)) { sel.value = String(best.id); loadDetections(); }
}

function matmul4(A, B) {
  return A.map((row) => [0, 1, 2, 3].map((j) => row.reduce((acc, v, k) => acc + v * B[k][j], 0)));
}

/** The selected capture's MCAP download, beside the capture select. */
function showCaptureLink() {
  const id = $("detect-form").elements.capture_id.value;
  $("capture-recording").replaceChildren(...(id ? [recordingLink("captures", Number(id))] : []));
}

function renderDoorSelect() {
  const sel = $("detect-form").elements.door_id;
  const keep = sel.value;
  sel.replaceChildren(...state.doors.map((d) => new Option(`#${d.id} ${d.name}`, d.id)));
  if (keep && state.doors.some((d) => String(d.id) === keep)) sel.value = keep;
  else pickNearestDoor();
  loadDetections();
}

async function loadDetections() {
  const doorId = $("detect-form").elements.door_id.value;
  const ul = $("detection-list");
  ul.replaceChildren();
  if (!doorId) return;
  const r = await api.detections(Number(doorId));
  if (!r.ok) { ul.innerHTML = `<li class="muted">${escapeHtml(r.reason)}</li>`; return; }
  for (const d of r.body.slice().reverse()) {
    const li = document.createElement("li");
    li.dataset.detectionId = d.id;
    li.classList.toggle("selected", detection && detection.id === d.id);
    const mm = d.distance_m == null ? "" : `${(1000 * d.distance_m).toFixed(1)} mm`;
    li.innerHTML = `<span>#${d.id} ${d.found ? "found" : "not found"} </span><span class="muted">capture ${d.capture_id ?? "—"} · ${mm}${d.applied_at ? " · applied" : ""}</span>`;
    li.firstChild.appendChild(badge(detectionOutcome(d)));
    li.appendChild(recordingLink("detections", d.id));
    li.addEventListener("click", () => showDetection(d.id));
    ul.appendChild(li);
  }
  if (!r.body.length) ul.innerHTML = '<li class="muted">none yet for this door</li>';
}

/** The selected capture's detections made without a door: found / reason, grasp point, handle type, σ. */
async function loadNoMapDetections() {
  const captureId = $("detect-form").elements.capture_id.value;
  const ul = $("no-map-list");
  $("no-map-title").textContent = captureId ? `(capture #${captureId})` : "";
  ul.replaceChildren();
  if (!captureId) return;
  const r = await api.doorlessDetections(Number(captureId));
  if (!r.ok) { ul.innerHTML = `<li class="muted">${escapeHtml(r.reason)}</li>`; return; }
  if ($("detect-form").elements.capture_id.value !== captureId) return; // another capture was picked meanwhile
  for (const d of r.body.slice().reverse()) {
    const est = d.estimate || {};
    const li = document.createElement("li");
    li.dataset.detectionId = d.id;
    li.classList.toggle("selected", detection && detection.id === d.id);
    const what = d.found
      ? `<span class="grasp" title="grasp point p_WH [m]">(${est.p_WH.map((v) => fmt(v, 3)).join(", ")}) m</span>`
        + ` · <span class="handle-type">${escapeHtml(est.handle_type ?? "—")}</span>`
        + ` · <span class="sigma" title="1-σ position">σ ${est.sigma_p_m == null ? "—" : (1000 * est.sigma_p_m).toFixed(1)} mm</span>`
      : `<span class="reason">${escapeHtml(d.reason)}</span>`;
    const applied = d.applied_at ? ` · applied to door ${d.applied_door_id ?? "(deleted)"}` : "";
    li.innerHTML = `<span class="found">#${d.id} ${d.found ? "found" : "not found"}</span><span class="muted">${what}${applied}</span>`;
    li.firstChild.after(badge(detectionOutcome(d)));
    li.appendChild(recordingLink("detections", d.id));
    li.addEventListener("click", () => showDetection(d.id));
    ul.appendChild(li);
  }
  if (!r.body.length) ul.innerHTML = '<li class="muted">none yet for this capture</li>';
}

/** Detect on the selected capture with no door: no prior to box the handle, so the learned detector does. */
async function runDetectWithoutMap() {
  const el = $("detect-form").elements;
  if (!el.capture_id.value) { showOutcomeMsg($("detect-msg"), refusedOutcome("No detection", 0, "pick a capture")); return; }
  const body = {};
  if (el.method.value) body.method = el.method.value;
  if (el.detector.value) body.detector = el.detector.value;
  setMsg($("detect-msg"), "detecting without a map…");
  const r = await api.detectWithoutMap(Number(el.capture_id.value), body);
  if (!r.ok) { showOutcomeMsg($("detect-msg"), refusedOutcome("Detection refused", r.status, r.reason)); return; }
  const o = detectionOutcome(r.body);
  o.text = `Detection #${r.body.id} without a map: ${r.body.found ? "handle found" : `not found — ${r.body.reason}`}`;
  showOutcomeMsg($("detect-msg"), o);
  await loadNoMapDetections();
  await showDetection(r.body.id);
}

async function runDetect() {
  const el = $("detect-form").elements;
  if (!el.door_id.value || !el.capture_id.value) { showOutcomeMsg($("detect-msg"), refusedOutcome("No detection", 0, "pick a door and a capture")); return; }
  const body = { capture_id: Number(el.capture_id.value) };
  if (el.method.value) body.method = el.method.value;
  if (el.detector.value) body.detector = el.detector.value;
  setMsg($("detect-msg"), "detecting…");
  const r = await api.detect(Number(el.door_id.value), body);
  if (!r.ok) { showOutcomeMsg($("detect-msg"), refusedOutcome("Detection refused", r.status, r.reason)); return; }
  showOutcomeMsg($("detect-msg"), detectionOutcome(r.body));
  await loadDetections();
  await showDetection(r.body.id);
}

export async function showDetection(id) {
  const r = await api.detection(id);
  if (!r.ok) { setMsg($("apply-msg"), r.reason, "bad"); return; }
  detection = r.body;
  for (const li of [...$("detection-list").children, ...$("no-map-list").children]) li.classList.toggle("selected", li.dataset.detectionId === String(id));
  setMsg($("apply-msg"), detection.applied_at ? `Applied to door ${detection.applied_door_id ?? detection.door_id ?? "(deleted)"} (version ${detection.applied_door_version}).`
    : detection.door_id == null ? "Made without a map: Apply writes it into the door picked above." : "");
  $("apply-detection").disabled = !detection.found;
  renderTable();
  renderTimings();
  await drawImages();
}

function renderTable() {
  const est = detection.estimate || {};
  const cmp = compareEstimate(est, detection.prior_X_WH);
  const pEst = est.p_WH;
  const pPrior = detection.prior_X_WH ? translation(detection.prior_X_WH) : null;
  const row = (label, a, b, unit = "") => `<tr><th>${label}</th><td class="num">${a}</td><td class="num">${b}</td><td>${unit}</td></tr>`;
  const vec = (p) => (p ? p.map((v) => fmt(v, 4)).join(", ") : "—");
  $("estimate-table").innerHTML = `<table class="data" id="estimate-vs-prior">
    <thead><tr><th></th><th>estimate</th><th>prior</th><th></th></tr></thead><tbody>
    ${row("p_WH", vec(pEst), vec(pPrior), "m")}
    ${row("n_W", vec(est.n_W), detection.prior_X_WH ? vec([0, 1, 2].map((i) => detection.prior_X_WH[i][2])) : "—")}
    </tbody></table>
    <table class="data"><tbody>
      <tr><th>found</th><td>${est.found ? "yes" : `no — ${escapeHtml(est.reason || detection.reason || "")}`}</td></tr>
      <tr><th>distance to prior</th><td class="num" id="distance-mm">${cmp ? cmp.distance_mm.toFixed(1) : "—"} mm</td></tr>
      <tr><th>angle to prior</th><td class="num" id="angle-deg">${cmp ? cmp.angle_deg.toFixed(2) : "—"}°</td></tr>
      <tr><th>σ (1-σ position)</th><td class="num" id="sigma-mm">${est.found && est.sigma_p_m != null ? (1000 * est.sigma_p_m).toFixed(1) : "—"} mm</td></tr>
      <tr><th>σ_n (1-σ normal)</th><td class="num" id="sigma-n-deg">${est.found && est.sigma_n_rad != null ? (180 / Math.PI * est.sigma_n_rad).toFixed(2) + "°" : "—"}${est.normal_source ? ` (${escapeHtml(est.normal_source)})` : ""}</td></tr>
      <tr><th>points in cluster</th><td class="num">${est.n_points ?? "—"}</td></tr>
      <tr><th>method / detector</th><td>${escapeHtml(est.method ?? "—")} / ${escapeHtml(est.detector ?? "—")}</td></tr>
      <tr><th>handle type</th><td>${escapeHtml(est.handle_type ?? "—")}</td></tr>
      <tr><th>box source / score</th><td id="box-source">${escapeHtml(est.box_source ?? "—")} / ${est.box_score == null ? "—" : fmt(est.box_score, 2)}</td></tr>
      <tr><th>confidence</th><td class="num" id="confidence">${est.confidence == null ? "—" : fmt(est.confidence, 2)}</td></tr>
      <tr><th>door</th><td id="detection-door">${detection.door_id == null ? "none (detected without a map: no prior)" : `#${detection.door_id}, version ${detection.door_version} at detection`}</td></tr>
    </tbody></table>`;
}

function renderTimings() {
  const t = (detection.estimate || {}).timing_ms || {};
  const total = t.total ?? Object.values(t).reduce((a, b) => a + b, 0);
  const max = Math.max(1, ...STAGES.map((s) => t[s] || 0));
  const rows = STAGES.filter((s) => s in t).concat(Object.keys(t).filter((k) => !STAGES.includes(k) && k !== "total"))
    .map((s) => `<tr><th>${escapeHtml(s)}</th><td class="num">${fmt(t[s], 1)} ms</td><td><span class="bar" style="width:${(120 * (t[s] || 0)) / max}px"></span></td></tr>`);
  $("timings").innerHTML = `<table class="data" id="timing-table"><thead><tr><th>stage</th><th>time</th><th></th></tr></thead>
    <tbody>${rows.join("")}<tr><th>total</th><td class="num">${fmt(total, 1)} ms</td><td></td></tr></tbody></table>`;
}

async function drawImages() {
  const est = detection.estimate || {};
  const frame = est.frame_index ?? 0;
  const rgb = $("rgb-canvas");
  const depth = $("depth-canvas");
  if (detection.capture_id == null) return;
  const [img, dimg] = await Promise.all([
    loadImage(`/api/captures/${detection.capture_id}/frames/${frame}/color.png`),
    loadImage(`/api/captures/${detection.capture_id}/frames/${frame}/depth.png`),
  ]);
  drawInto(rgb, img, "colour image unavailable");
  drawInto(depth, dimg, "depth image unavailable");
  if (!img) return;
  const ctx = rgb.getContext("2d");
  const shown = detection.id;
  const { uv: cluster, source, frameMismatch, project } = await clusterPixels(est, frame);
  if (!detection || detection.id !== shown) return; // another detection was opened meanwhile
  if (cluster.length) {
    ctx.fillStyle = "rgba(255,0,220,0.85)";
    const r = Math.max(2, Math.round(img.width / 400));
    for (const [u, v] of cluster) ctx.fillRect(u - r / 2, v - r / 2, r, r);
  }
  if (est.box_xyxy) {
    const [x0, y0, x1, y1] = est.box_xyxy;
    ctx.strokeStyle = "#ffd400";
    ctx.lineWidth = Math.max(2, img.width / 400);
    ctx.strokeRect(x0, y0, x1 - x0, y1 - y0);
    ctx.fillStyle = "#ffd400";
    ctx.font = `${Math.round(img.width / 50)}px sans-serif`;
    ctx.fillText(`${est.detector ?? "detector"} box`, x0, Math.max(12, y0 - 4));
  }
  $("cluster-note").textContent = source === "cluster"
    ? `${cluster.length} handle-cluster pixels (magenta): the detector's own cluster in frame ${frame} (at most 4000, evenly subsampled)`
    : source === "candidates"
      ? `Reconstruction (this detection was stored without cluster pixels): ${cluster.length} candidate points (magenta), `
        + `the capture's cloud ${lo_hi()} off the estimated door plane, inside the box`
        + (frameMismatch ? " (cloud of the last frame, estimate of another)" : "")
      : "no handle points to show";
  if (project) { // grasp points: estimate (red) and prior (blue), projected into the frame
    const prior = detection.prior_X_WH ? translation(detection.prior_X_WH) : null;
    drawGraspMarks(ctx, [[est.p_WH, "#ff2020"], [prior, "#2a7bff"]], project, img.width);
  }
  rgb.dataset.clusterPixels = String(cluster.length);
  rgb.dataset.clusterSource = source;
  rgb.dataset.hasBox = est.box_xyxy ? "1" : "0";
}

// DetectConfig's defaults for candidate handle points: this far off the door plane, camera side [m]
const MIN_HEIGHT_M = 0.012;
const MAX_HEIGHT_M = 0.15;

/** Pixels of the handle's points. The detector's own cluster pixels (`estimate.cluster_uv`, in the
 * reference frame) when the detection has them; only for older detections stored without them, a
 * reconstruction: points of the capture's cloud off the estimated door plane by min..max height on the
 * camera side, projected into the reference frame, inside the box (labelled as such by the caller). */
async function clusterPixels(est, frame) {
  const cap = detection.capture_id == null ? null : await api.capture(detection.capture_id);
  const X_WC = cap?.ok && cap.body.X_WC ? cap.body.X_WC[Math.min(frame, cap.body.X_WC.length - 1)]
    : [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]];
  const X_CW = invert4(X_WC);
  const K = cap?.ok ? cap.body.K : null;
  const project = K ? projector(X_WC, K) : null;
  const given = est.cluster_uv ?? detection.cluster_uv ?? detection.debug?.cluster_uv;
  if (Array.isArray(given)) return { uv: given, source: given.length ? "cluster" : "none", project };
  if (!est.found || !est.plane_W || !est.box_xyxy || !cap?.ok) return { uv: [], source: "none", project };
  const r = await fetch(`/api/captures/${detection.capture_id}/cloud?format=bin&max_points=400000`);
  if (!r.ok) return { uv: [], source: "none", project };
  const n = Number(r.headers.get("X-Points"));
  const xyz = new Float32Array(await r.arrayBuffer(), 0, 3 * n);
  const [a, b, c, d] = est.plane_W;
  const lo = Number(detection.config?.min_height_m ?? MIN_HEIGHT_M);
  const hi = Number(detection.config?.max_height_m ?? MAX_HEIGHT_M);
  const [x0, y0, x1, y1] = est.box_xyxy;
  const uv = [];
  for (let i = 0; i < n; i++) {
    const px = xyz[3 * i], py = xyz[3 * i + 1], pz = xyz[3 * i + 2];
    const h = a * px + b * py + c * pz + d; // n_W points to the camera side
    if (h < lo || h > hi) continue;
    const xc = X_CW[0][0] * px + X_CW[0][1] * py + X_CW[0][2] * pz + X_CW[0][3];
    const yc = X_CW[1][0] * px + X_CW[1][1] * py + X_CW[1][2] * pz + X_CW[1][3];
    const zc = X_CW[2][0] * px + X_CW[2][1] * py + X_CW[2][2] * pz + X_CW[2][3];
    if (zc <= 1e-6) continue;
    const u = K[0][0] * xc / zc + K[0][2];
    const v = K[1][1] * yc / zc + K[1][2];
    if (u >= x0 && u <= x1 && v >= y0 && v <= y1) uv.push([u, v]);
  }
  return { uv, source: "candidates", frameMismatch: frame !== cap.body.n_frames - 1, project };
}

function lo_hi() {
  const lo = Number(detection.config?.min_height_m ?? MIN_HEIGHT_M) * 1000;
  const hi = Number(detection.config?.max_height_m ?? MAX_HEIGHT_M) * 1000;
  return `${lo.toFixed(0)}–${hi.toFixed(0)} mm`;
}

function drawInto(canvas, img, missing) {
  const ctx = canvas.getContext("2d");
  if (!img) {
    ctx.fillStyle = "#222";
    ctx.fillRect(0, 0, canvas.width, canvas.height);
    ctx.fillStyle = "#aaa";
    ctx.fillText(missing, 10, 20);
    return;
  }
  canvas.width = img.width;
  canvas.height = img.height;
  ctx.drawImage(img, 0, 0);
}

async function applyDetection() {
  if (!detection) return;
  // a detection made without a map has no door of its own: it goes into the door picked in the form
  const noMap = detection.door_id == null;
  const doorId = noMap ? Number($("detect-form").elements.door_id.value) || null : detection.door_id;
  if (noMap && doorId == null) {
    setMsg($("apply-msg"), "Not applied: this detection was made without a map; pick the door to write it into (Door, above).", "bad");
    return;
  }
  const door = doorById(doorId);
  const target = $("apply-target").value;
  const r = await api.applyDetection(detection.id, target, door ? door.version : undefined, noMap ? doorId : undefined);
  if (r.ok) {
    const v = r.body.version ?? r.body.door?.version;
    setMsg($("apply-msg"), `Applied: door ${doorId} now at version ${v}.`, "ok");
    await refreshDoors();
    await loadDetections();
    await loadNoMapDetections();
  } else if (r.status === 409) {
    setMsg($("apply-msg"), `Not applied — the door changed since this page loaded it (409: ${r.reason}). Reloaded the door list; press Apply again to apply to the new version.`, "bad");
    await refreshDoors();
  } else {
    setMsg($("apply-msg"), `Not applied (${r.status}): ${r.reason}`, "bad");
  }
}

export function currentDetection() { return detection; }
