// Live tab: robot status, frame rate, last estimate, replans, from the WebSocket /api/live, and the
// watched robot's pictures and plots (live_view.js). Reconnects with back-off; frame rate is measured
// here from arriving live frames when the server does not send one. A click on a robot's row watches it.

import { escapeHtml } from "./editor.js";
import { drawPlots, frameArrived, HISTORY_S, liveCounters, retitle, tabShown, watch, watchedRobot } from "./live_view.js";
import { keepLiveFrame } from "./upload.js";
import { fmt, on, robotById } from "./state.js";

const $ = (id) => document.getElementById(id);
const robots = new Map(); // robot_id -> {state, frameTimes: [], replans, lastEstimate}
let socket = null;
let retryMs = 500;
let onEvent = null;

export function initLive(eventCallback) {
  onEvent = eventCallback;
  connect();
  setInterval(render, 500);
  $("live-robots").querySelector("tbody").addEventListener("click", (e) => {
    const tr = e.target.closest("tr[data-robot-id]");
    if (tr) watchRobot(Number(tr.dataset.robotId));
  });
  $("live-keep").addEventListener("click", () => { if (watchedRobot() != null) keepLiveFrame(watchedRobot(), $("live-keep-msg")); });
  on("robots", (list) => {
    if (watchedRobot() == null && list.length) watchRobot(firstRobot(list));
    else if (watchedRobot() != null) retitle(`#${watchedRobot()} ${robotName(watchedRobot())}`);
  });
  on("tab", (name) => { if (name === "live") { tabShown(); plotWatched(); } });
  window.doorkitLive = { robots, counters: liveCounters, watchRobot };
}

function robotName(id) { return robotById(id)?.name || robots.get(id)?.state?.name || ""; }

/** The robot to watch first: one streaming now, else one with a known pose (the demo's), else the first. */
function firstRobot(list) {
  const streaming = list.find((r) => robots.get(r.id)?.state?.connected);
  return (streaming || list.find((r) => r.M) || list[0]).id;
}

export function watchRobot(id) {
  watch(id, `#${id} ${robotName(id)}`);
  render();
  plotWatched();
}

function plotWatched() {
  const id = watchedRobot();
  if (id != null && robots.has(id) && $("tab-live").classList.contains("active")) drawPlots(robots.get(id).history);
}

function connect() {
  const url = `${location.protocol === "https:" ? "wss" : "ws"}://${location.host}/api/live`;
  try {
    socket = new WebSocket(url);
  } catch (err) {
    $("live-status").textContent = `cannot open ${url}: ${err.message}`;
    return;
  }
  socket.addEventListener("open", () => { retryMs = 500; $("live-status").textContent = `connected to ${url}`; });
  socket.addEventListener("close", () => {
    $("live-status").textContent = `disconnected; retrying in ${(retryMs / 1000).toFixed(1)} s`;
    setTimeout(connect, retryMs);
    retryMs = Math.min(10000, retryMs * 2);
  });
  socket.addEventListener("message", (e) => {
    const t0 = performance.now();
    let msg;
    try { msg = JSON.parse(e.data); } catch { return; }
    handle(msg);
    liveCounters.parseMs += performance.now() - t0;
  });
}

function entry(id) {
  if (!robots.has(id)) robots.set(id, { state: {}, frameTimes: [], replans: 0, lastEstimate: null, frames: 0, history: [], lastP: null });
  return robots.get(id);
}

const trialsSeen = new Set(); // simulated trials streaming (their samples are not a robot's state)

export function handle(msg) {
  const kind = msg.kind || msg.type;
  const p = msg.payload || msg.data || msg;
  if (kind === "robot.state" && p && p.trial_id != null) {
    // a simulated trial's telemetry (10-20 Hz): one log line per trial, never a robot's row
    if (!trialsSeen.has(p.trial_id)) { trialsSeen.add(p.trial_id); log("trial.streaming", { plan_id: null, trial_id: p.trial_id }); }
    if (onEvent) onEvent(kind, p);
    return;
  }
  log(kind, p);
  if (onEvent) onEvent(kind, p);
  if (kind === "hello") { // the server's snapshot of every robot it has seen since it started
    for (const s of (p && p.robots) || []) if (s.robot_id != null) entry(s.robot_id).state = { ...s };
    return;
  }
  if (p == null || p.robot_id == null) return;
  const r = entry(p.robot_id);
  if (kind === "robot.state") {
    r.state = { ...r.state, ...p };
    if (p.replans != null) r.replans = p.replans;
    if (p.last_estimate) r.lastEstimate = p.last_estimate;
  } else if (kind === "live.frame") {
    const now = performance.now();
    r.frameTimes.push(now);
    while (r.frameTimes.length && now - r.frameTimes[0] > 5000) r.frameTimes.shift();
    r.frames += 1;
    if (p.estimate) r.lastEstimate = p.estimate;
    if (p.replan) { r.replans += 1; r.lastReplan = new Date().toLocaleTimeString(); }
    r.state.connected = true;
    record(r, p, now);
    if (watchedRobot() == null) watchRobot(p.robot_id);
    if (p.robot_id === watchedRobot()) { frameArrived(p.robot_id); plotWatched(); }
  }
}

/** One sample of the robot's time plots: the estimate's offset to the prior and its move since the last
 * estimate [mm], σ [mm], the frame rate [Hz], the replans so far. */
function record(r, p, now) {
  const est = p.estimate || null;
  const found = est && est.found && Array.isArray(est.p_WH);
  const move = found && r.lastP ? 1000 * Math.hypot(...est.p_WH.map((v, k) => v - r.lastP[k])) : null;
  if (found) r.lastP = est.p_WH;
  r.history.push({
    t: now, moveMm: move, priorMm: found && p.distance_m != null ? 1000 * p.distance_m : null,
    sigmaMm: found && est.sigma_p_m != null ? 1000 * est.sigma_p_m : null,
    fps: p.fps ?? measuredFps(r), replans: Math.max(r.state.replans ?? 0, r.replans), replan: Boolean(p.replan),
  });
  while (r.history.length && now - r.history[0].t > HISTORY_S * 1000) r.history.shift();
}

function measuredFps(r) {
  const t = r.frameTimes;
  if (t.length < 2) return null;
  return (1000 * (t.length - 1)) / (t[t.length - 1] - t[0]);
}

function render() {
  const tbody = $("live-robots").querySelector("tbody");
  const rows = [];
  for (const [id, r] of robots) {
    const s = r.state;
    const fps = s.fps ?? measuredFps(r);
    const est = r.lastEstimate;
    const estText = est ? (est.found ? `p_WH ${est.p_WH.map((v) => fmt(v, 3)).join(", ")} m, σ ${fmt((est.sigma_p_m ?? 0) * 1000, 1)} mm` : `not found: ${escapeHtml(est.reason || "")}`) : "—";
    rows.push(`<tr data-robot-id="${id}"${Number(id) === watchedRobot() ? ' class="selected"' : ""}><td>#${id} ${escapeHtml(robotName(Number(id)) || s.name || "")}</td><td>${s.connected === false ? "offline" : "streaming"}</td>
      <td class="num fps">${fps == null ? "—" : fps.toFixed(1)} Hz</td><td class="num">${s.frames ?? r.frames}</td>
      <td class="num replans">${Math.max(s.replans ?? 0, r.replans)}${r.lastReplan ? ` <span class="muted">(last ${r.lastReplan})</span>` : ""}</td><td>${estText}</td></tr>`);
  }
  tbody.innerHTML = rows.join("") || '<tr><td colspan="6" class="muted">no robot streaming</td></tr>';
}

function log(kind, p) {
  const ol = $("live-log");
  const li = document.createElement("li");
  const id = p && (p.robot_id ?? p.trial_id ?? p.door_id ?? p.plan_id ?? p.detection_id ?? p.map_id);
  li.textContent = `${new Date().toLocaleTimeString()} ${kind}${id != null ? ` #${id}` : ""}${p && p.replan ? " REPLAN" : ""}`;
  ol.prepend(li);
  while (ol.children.length > 60) ol.lastChild.remove();
}
