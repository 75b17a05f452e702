// Live tab, the watched robot: its latest colour frame with the detection drawn (box, handle points,
// grasp point estimated / prior), its depth beside it, and time plots of the estimate's movement, σ,
// the frame rate and the replans.
//
// Kept light so that many robots streaming never stall the page: the pictures are fetched for the
// watched robot only, at most one fetch in flight (a frame that arrives meanwhile asks for one more,
// the newest), decoded off the main thread (createImageBitmap), and only while the Live tab is shown.
// Every robot's samples are kept (a ring of HISTORY_S seconds); the plots draw the watched one's.

import { api } from "./api.js";
import { projector } from "./geometry.js";
import { drawGraspMarks } from "./overlay.js";

const $ = (id) => document.getElementById(id);
export const HISTORY_S = 60;

let watching = null; // robot id
let busy = false;
let again = false;
// what the page did, for scripted checks and tests/web/bench_live_console.py; *Ms: main-thread time spent
export const liveCounters = { fetched: 0, drawn: 0, skippedHidden: 0, lastSeq: null, plotDraws: 0, drawMs: 0,
  drawMaxMs: 0, plotMs: 0, parseMs: 0 };

export function watchedRobot() { return watching; }

/** The watched robot's label changed (its name came with /api/robots). */
export function retitle(label) { if (watching != null) $("live-title").textContent = `Robot ${label}`; }

/** Watch this robot (null: none); its latest frame is fetched at once. */
export function watch(robotId, label) {
  watching = robotId;
  $("live-title").textContent = robotId == null ? "No robot streaming" : `Robot ${label}`;
  $("live-keep").disabled = robotId == null;
  for (const c of [$("live-rgb"), $("live-depth")]) {
    c.getContext("2d").clearRect(0, 0, c.width, c.height);
    delete c.dataset.seq;
  }
  $("live-frame-note").textContent = "";
  if (robotId != null) refresh();
}

function liveTabShown() { return $("tab-live").classList.contains("active") && !document.hidden; }

/** A frame of ``robotId`` was processed (live.frame): fetch the pictures if it is the watched one. */
export function frameArrived(robotId) {
  if (robotId === watching) refresh();
}

/** The Live tab was shown: bring the pictures up to date. */
export function tabShown() { if (watching != null) refresh(); }

async function bitmap(url) {
  const r = await fetch(url, { cache: "no-store" });
  if (!r.ok) return null;
  try { return await createImageBitmap(await r.blob()); } catch { return null; }
}

async function refresh() {
  if (busy) { again = true; return; }
  if (!liveTabShown()) { liveCounters.skippedHidden += 1; return; }
  busy = true;
  const id = watching;
  try {
    const r = await api.robotLatest(id);
    if (!r.ok) { $("live-frame-note").textContent = r.reason; return; }
    const view = r.body;
    const [rgb, depth] = await Promise.all([bitmap(`/api/robots/${id}/frame.jpg?seq=${view.seq}`),
      bitmap(`/api/robots/${id}/depth.png?seq=${view.seq}`)]);
    liveCounters.fetched += 1;
    if (id !== watching) return; // another robot was picked meanwhile
    const t0 = performance.now();
    drawFrame($("live-rgb"), rgb, view);
    drawPicture($("live-depth"), depth);
    const ms = performance.now() - t0;
    liveCounters.drawMs += ms;
    liveCounters.drawMaxMs = Math.max(liveCounters.drawMaxMs, ms);
    const est = view.estimate || {};
    $("live-frame-note").textContent = `frame ${view.seq} at ${new Date(view.at).toLocaleTimeString()} · `
      + (est.found ? `${est.handle_type ?? "handle"} found, ${(est.cluster_uv || []).length} handle points`
        : `not found: ${est.reason || view.error || "no estimate"}`)
      + (view.distance_m != null ? ` · ${(1000 * view.distance_m).toFixed(1)} mm from the prior` : "");
    liveCounters.drawn += 1;
    liveCounters.lastSeq = view.seq;
  } finally {
    busy = false;
    if (again) { again = false; refresh(); }
  }
}

function drawPicture(canvas, img) {
  const ctx = canvas.getContext("2d");
  if (!img) { ctx.clearRect(0, 0, canvas.width, canvas.height); return null; }
  if (canvas.width !== img.width || canvas.height !== img.height) { canvas.width = img.width; canvas.height = img.height; }
  ctx.drawImage(img, 0, 0);
  img.close();
  return ctx;
}

function drawFrame(canvas, img, view) {
  const w = img ? img.width : canvas.width;
  const ctx = drawPicture(canvas, img);
  if (!ctx) return;
  const est = view.estimate || {};
  const uv = Array.isArray(est.cluster_uv) ? est.cluster_uv : [];
  ctx.fillStyle = "rgba(255,0,220,0.85)";
  const r = Math.max(2, Math.round(w / 400));
  ctx.beginPath(); // one path, one fill: thousands of fillRect calls cost the main thread more
  for (const [u, v] of uv) ctx.rect(u - r / 2, v - r / 2, r, r);
  ctx.fill();
  if (est.box_xyxy) {
    const [x0, y0, x1, y1] = est.box_xyxy;
    ctx.strokeStyle = "#ffd400";
    ctx.lineWidth = Math.max(2, w / 400);
    ctx.strokeRect(x0, y0, x1 - x0, y1 - y0);
  }
  const prior = view.prior_X_WH ? [view.prior_X_WH[0][3], view.prior_X_WH[1][3], view.prior_X_WH[2][3]] : null;
  if (view.X_WC && view.K) {
    drawGraspMarks(ctx, [[est.found ? est.p_WH : null, "#ff2020"], [prior, "#2a7bff"]], projector(view.X_WC, view.K), w);
  }
  canvas.dataset.seq = String(view.seq);
  canvas.dataset.clusterPixels = String(uv.length);
  canvas.dataset.hasBox = est.box_xyxy ? "1" : "0";
  canvas.dataset.found = est.found ? "1" : "0";
}

// ------------------------------------------------------------------ plots

/** One sample per processed frame of a robot (live.js keeps them): t [ms, performance.now], moveMm,
 * priorMm, sigmaMm, fps, replans, replan. */
export function drawPlots(history) {
  const now = performance.now();
  const tStart = now;
  const t0 = now - HISTORY_S * 1000;
  const pick = (key) => history.filter((h) => h.t >= t0 && h[key] != null).map((h) => [h.t, h[key]]);
  plot($("plot-move"), t0, now, [{ points: pick("priorMm"), color: "#d62728" }, { points: pick("moveMm"), color: "#888" }], "mm");
  plot($("plot-sigma"), t0, now, [{ points: pick("sigmaMm"), color: "#2459b8" }], "mm");
  plot($("plot-fps"), t0, now, [{ points: pick("fps"), color: "#11783c" }], "Hz");
  plot($("plot-replans"), t0, now, [{ points: pick("replans"), color: "#762a83", step: true }], "",
    history.filter((h) => h.t >= t0 && h.replan).map((h) => h.t));
  liveCounters.plotDraws += 1;
  liveCounters.plotMs += performance.now() - tStart;
}

function plot(canvas, t0, t1, series, unit, ticks = []) {
  const ctx = canvas.getContext("2d");
  const W = canvas.width, H = canvas.height, pad = 4, left = 34;
  ctx.clearRect(0, 0, W, H);
  const values = series.flatMap((s) => s.points.map((p) => p[1]));
  const hi = Math.max(1e-9, ...values, 0) * 1.15 || 1;
  const x = (t) => left + ((W - left - pad) * (t - t0)) / (t1 - t0);
  const y = (v) => H - pad - ((H - 2 * pad) * v) / hi;
  ctx.strokeStyle = "#e3e6eb";
  ctx.lineWidth = 1;
  ctx.beginPath(); ctx.moveTo(left, y(0)); ctx.lineTo(W - pad, y(0)); ctx.moveTo(left, y(hi / 1.15)); ctx.lineTo(W - pad, y(hi / 1.15)); ctx.stroke();
  ctx.fillStyle = "#6b7280";
  ctx.font = "10px sans-serif";
  ctx.fillText(fmtAxis(hi / 1.15), 2, y(hi / 1.15) + 3);
  ctx.fillText(`0 ${unit}`, 2, y(0));
  ctx.fillText(`${HISTORY_S} s`, left + 2, 10);
  for (const t of ticks) { ctx.strokeStyle = "#762a83"; ctx.beginPath(); ctx.moveTo(x(t), H - pad); ctx.lineTo(x(t), H - pad - 10); ctx.stroke(); }
  for (const s of series) {
    if (!s.points.length) continue;
    ctx.strokeStyle = s.color;
    ctx.lineWidth = 1.5;
    ctx.beginPath();
    s.points.forEach(([t, v], i) => {
      if (i === 0) ctx.moveTo(x(t), y(v));
      else { if (s.step) ctx.lineTo(x(t), y(s.points[i - 1][1])); ctx.lineTo(x(t), y(v)); }
    });
    ctx.stroke();
    const last = s.points[s.points.length - 1][1];
    ctx.fillStyle = s.color;
    ctx.fillText(fmtAxis(last), W - 40, 10 + 11 * series.indexOf(s));
  }
  canvas.dataset.points = String(series.reduce((n, s) => n + s.points.length, 0));
}

function fmtAxis(v) { return Math.abs(v) >= 100 ? v.toFixed(0) : Math.abs(v) >= 10 ? v.toFixed(1) : v.toFixed(2); }
