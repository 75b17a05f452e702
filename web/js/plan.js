// Plan tab: pick a door, Build plan, preview the base path on the 2D map (with a time scrubber)
// and the arm in 3D (the viser iframe); a refused plan shows the planner's reason and the part.

import { api } from "./api.js";
import { escapeHtml } from "./editor.js";
import { drawDoor, MapCanvas } from "./map_canvas.js";
import { doorById, fmt, on, recordingLink, setMsg, state } from "./state.js";
import { badge, planOutcome, refusedOutcome, showOutcome } from "./outcome.js";
import { initTrials, showTrialsFor } from "./trials.js";

// the base path drawn in the colour of its phase; a pass (hold_open, pass) in blue-green, through the doorway
const PHASE_COLORS = { approach: "#1a9850", grasp: "#2166ac", turn: "#762a83", unlatch: "#762a83", swing: "#d95f02", open: "#d95f02", hold_open: "#01665e", release: "#666", retreat: "#666", pass: "#35978f" };

let view;
let plan = null; // PlanPublic
let doorId = null;
const $ = (id) => document.getElementById(id);

export function initPlan() {
  view = new MapCanvas($("plan-canvas"));
  view.overlays.push(drawOverlay);
  on("map", async (map) => { await view.setMap(map, map ? `/api/maps/${map.id}/image.png` : null); });
  on("doors", () => renderDoors());
  on("door-selected", (door) => { doorId = door.id; renderDoors(); });
  $("plan-form").addEventListener("submit", (e) => { e.preventDefault(); buildPlan(); });
  $("plan-t").addEventListener("input", () => { view.draw(); sendCursor(); });
  on("robots", renderRobots);
  $("plan-form").elements.robot_id.addEventListener("change", () => { robotChosen = true; });
  initTrials();
}

let viserUrl = null;

/** The 3D view's address; the iframe loads it only once the Plan tab is shown (a WebGL page
 * costs CPU even while hidden). */
export function setViserUrl(url, note) {
  viserUrl = url;
  $("viser-note").textContent = note || "";
  if ($("tab-plan").classList.contains("active")) showViser();
}

export function showViser() {
  const frame = $("viser-frame");
  if (viserUrl && frame.src !== viserUrl) frame.src = viserUrl;
}

let robotChosen = false; // the user picked in the Robot list: never override that

function renderRobots(robots) {
  const sel = $("plan-form").elements.robot_id;
  const keep = sel.value;
  sel.replaceChildren(new Option("none (use start below)", ""),
    ...robots.map((robot) => new Option(`${robot.name} (#${robot.id})${robot.M ? "" : " — no base pose yet"}`, robot.id)));
  if (robotChosen || keep) { sel.value = robots.some((r) => String(r.id) === keep) ? keep : ""; return; }
  // the first robot whose base pose is known (the demo's robot): a plan starts where it stands, unless a
  // start is typed below
  const known = robots.find((robot) => robot.M);
  if (known) sel.value = String(known.id);
}

function renderDoors() {
  const ul = $("plan-door-list");
  ul.replaceChildren(...state.doors.map((d) => {
    const li = document.createElement("li");
    li.dataset.doorId = d.id;
    li.classList.toggle("selected", d.id === doorId);
    li.innerHTML = `<span>${escapeHtml(d.name)}</span><span class="muted">#${d.id} v${d.version}</span>`;
    li.addEventListener("click", () => { doorId = d.id; plan = null; renderDoors(); renderResult(); loadPlans(); view.draw(); focusDoor(); });
    return li;
  }));
  if (!state.doors.length) ul.innerHTML = '<li class="muted">no doors: add one in “Map &amp; doors”</li>';
}

/** Every 3D view frames the picked door (POST /api/doors/{id}/focus), from the typed start if any. */
function focusDoor() {
  if (doorId == null) return;
  const el = $("plan-form").elements;
  const fromXY = el.x.value !== "" && el.y.value !== "" ? [Number(el.x.value), Number(el.y.value)] : null;
  api.focusDoor(doorId, fromXY).then((r) => setMsg($("plan-cursor-msg"), r.ok ? "" : `3D view not moved: ${r.reason}`, r.ok ? "" : "error"));
}

async function loadPlans() {
  const ul = $("plan-list");
  ul.replaceChildren();
  if (doorId == null) return;
  const r = await api.plans(doorId);
  if (!r.ok) return;
  for (const p of r.body.slice().reverse()) {
    const li = document.createElement("li");
    li.dataset.planId = p.id;
    li.innerHTML = `<span>plan #${p.id} </span><span class="muted">${p.n_waypoints} wp · ${fmt(p.duration_s, 1)} s · ${escapeHtml(p.trigger)}</span>`;
    li.firstChild.appendChild(badge(planOutcome(p)));
    li.appendChild(recordingLink("plans", p.id));
    li.addEventListener("click", async () => {
      const full = await api.plan(p.id);
      if (full.ok) { plan = full.body; renderResult(); view.draw(); }
    });
    ul.appendChild(li);
  }
}

async function buildPlan() {
  const res = $("plan-result");
  if (doorId == null) { showOutcome(res, refusedOutcome("No plan", 0, "pick a door first")); return; }
  const el = $("plan-form").elements;
  const body = {};
  if (el.face.value) body.face = el.face.value;
  if (el.robot_id.value) body.robot_id = Number(el.robot_id.value);
  if (el.x.value !== "" && el.y.value !== "")
    body.base_start_xytheta = [Number(el.x.value), Number(el.y.value), (Number(el.theta_deg.value || 0) * Math.PI) / 180];
  $("build-plan").disabled = true;
  res.className = "result";
  res.textContent = "planning…";
  const r = await api.buildPlan(doorId, body);
  $("build-plan").disabled = false;
  if (!r.ok) {
    plan = null;
    showOutcome(res, refusedOutcome("No plan", r.status, r.reason));
    showTrialsFor(null);
    view.draw();
    return;
  }
  plan = r.body;
  renderResult();
  loadPlans();
  view.draw();
}

// The 3D view follows the scrubber through the API (POST /api/plans/{id}/cursor -> plan.cursor):
// at most one request in flight, the latest position sent when it returns.
let cursorBusy = false;
let cursorPending = false;
async function sendCursor() {
  if (!plan || plan.status !== "ok") return;
  if (cursorBusy) { cursorPending = true; return; }
  cursorBusy = true;
  const r = await api.planCursor(plan.id, Number($("plan-t").value));
  cursorBusy = false;
  setMsg($("plan-cursor-msg"), r.ok ? "" : `3D view not moved: ${r.reason}`, r.ok ? "" : "error");
  if (cursorPending) { cursorPending = false; sendCursor(); }
}

function waypoints() {
  return plan && plan.result && Array.isArray(plan.result.waypoints) ? plan.result.waypoints : [];
}

function renderResult() {
  const res = $("plan-result");
  const slider = $("plan-t");
  showTrialsFor(plan);
  if (!plan) { res.className = "result"; res.textContent = ""; delete res.dataset.outcome; slider.disabled = true; return; }
  const wps = waypoints();
  const ok = plan.status === "ok";
  const timing = plan.result && plan.result.timing_ms ? Object.entries(plan.result.timing_ms).map(([k, v]) => `${k} ${fmt(v, 0)} ms`).join(", ") : "";
  const o = planOutcome(plan);
  if (ok) {
    o.text = `Plan #${plan.id}: ${wps.length} waypoints, ${fmt(plan.duration_s, 1)} s${plan.face ? `, face ${plan.face}` : ""}`;
    showOutcome(res, o, `<br>${escapeHtml(plan.reason || "")}<br><span class="muted">planner: ${escapeHtml(timing)}</span>`);
  } else {
    o.text = `Plan #${plan.id} refused by the planner:`;
    showOutcome(res, o, ` <span class="reason">${escapeHtml(plan.reason)}</span>`
      + (plan.colliding_part ? `<br>colliding part: <b class="colliding">${escapeHtml(plan.colliding_part)}</b>` : ""));
  }
  if (wps.length) fitTo(wps.map((w) => w.base_xytheta));
  slider.disabled = wps.length < 2;
  slider.max = wps.length ? wps[wps.length - 1].t : 1;
  slider.value = 0;
}

/** Zoom the 2D view onto these W points (the plan's base path and the door). */
function fitTo(points) {
  const door = doorById(doorId);
  const pts = points.map((p) => [p[0], p[1]]);
  if (door) pts.push([door.spec.X_WD[0][3], door.spec.X_WD[1][3]]);
  const uv = pts.map((p) => v2img(p));
  const u0 = Math.min(...uv.map((q) => q[0])), u1 = Math.max(...uv.map((q) => q[0]));
  const v0 = Math.min(...uv.map((q) => q[1])), v1 = Math.max(...uv.map((q) => q[1]));
  const margin = 2.0 / view.map.resolution_m; // 2 m around
  const w = u1 - u0 + 2 * margin, h = v1 - v0 + 2 * margin;
  const scale = Math.min(view.canvas.width / w, view.canvas.height / h);
  view.fit();
  // a plan across much of the map is shown on the whole map (zooming in would cut the map's sides off);
  // a short one is zoomed onto
  if (view.scale >= 0.6 * scale) { view._userMoved = false; return; }
  view.scale = scale;
  view.tx = view.canvas.width / 2 - view.scale * (u0 + u1) / 2;
  view.ty = view.canvas.height / 2 - view.scale * (v0 + v1) / 2;
  view._userMoved = true;
}

function v2img(p) { return view.screenToImage(view.worldToScreen(p)); }

function poseAt(t) {
  const wps = waypoints();
  if (!wps.length) return null;
  let k = 0;
  while (k + 1 < wps.length && wps[k + 1].t <= t) k++;
  return wps[k];
}

function openingAt(t) {
  const wps = waypoints();
  if (!wps.length || plan.door_id !== doorId) return 0;
  let k = 0;
  while (k + 1 < wps.length && wps[k + 1].t <= t) k++;
  const a0 = wps[k].door_angle_rad || 0;
  if (k + 1 >= wps.length) return a0;
  const u = (t - wps[k].t) / Math.max(1e-9, wps[k + 1].t - wps[k].t);
  return a0 + u * ((wps[k + 1].door_angle_rad || 0) - a0);
}

function drawOverlay(ctx, v) {
  const tNow = Number($("plan-t").value);
  for (const d of state.doors)
    drawDoor(ctx, v, d.spec, { selected: d.id === doorId, openingRad: d.id === doorId && plan ? openingAt(tNow) : 0 });
  const wps = waypoints();
  if (wps.length >= 2) {
    ctx.lineWidth = 3;
    for (let i = 0; i + 1 < wps.length; i++) {
      const a = v.worldToScreen(wps[i].base_xytheta);
      const b = v.worldToScreen(wps[i + 1].base_xytheta);
      ctx.strokeStyle = PHASE_COLORS[wps[i].phase] || "#1a9850";
      ctx.beginPath();
      ctx.moveTo(a[0], a[1]);
      ctx.lineTo(b[0], b[1]);
      ctx.stroke();
    }
    const t = Number($("plan-t").value);
    const w = poseAt(t);
    if (w) {
      drawBase(ctx, v, w.base_xytheta);
      $("plan-t-label").textContent = `${t.toFixed(2)} s · ${w.phase}`;
    }
  } else if (wps.length === 1) drawBase(ctx, v, wps[0].base_xytheta);
}

function drawBase(ctx, v, [x, y, th]) {
  // footprint of the mecanum base, ~0.6 x 0.5 m, with a heading tick
  const c = Math.cos(th);
  const s = Math.sin(th);
  const pts = [[0.3, 0.25], [0.3, -0.25], [-0.3, -0.25], [-0.3, 0.25]].map(([a, b]) => v.worldToScreen([x + c * a - s * b, y + s * a + c * b]));
  ctx.fillStyle = "rgba(30,120,220,0.35)";
  ctx.strokeStyle = "#1e64c8";
  ctx.lineWidth = 2;
  ctx.beginPath();
  pts.forEach(([px, py], i) => (i ? ctx.lineTo(px, py) : ctx.moveTo(px, py)));
  ctx.closePath();
  ctx.fill();
  ctx.stroke();
  const o = v.worldToScreen([x, y]);
  const f = v.worldToScreen([x + 0.4 * c, y + 0.4 * s]);
  ctx.beginPath();
  ctx.moveTo(o[0], o[1]);
  ctx.lineTo(f[0], f[1]);
  ctx.stroke();
}

export function selectedPlan() { return plan; }
export function planView() { return view; }
export function selectPlanDoor(id) { doorId = id; renderDoors(); }
export { doorById };
