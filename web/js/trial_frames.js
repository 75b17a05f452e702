// Plan tab, "Simulation" box: what the robot saw in a trial (GET /api/trials/{id}/frames). One figure a
// look: the captured image (downscaled, as the record keeps it) with the detector's box (yellow), the
// true handle (green ring: where it is in the image) and the estimate (red cross: where the camera saw
// it, through the camera pose the robot believed), and beside it the estimate against the truth: found
// or not (why), the box's source and score, the error [mm] in the frame the robot believes it is in
// (the trial's estimate error) and in W, σ.

import { api } from "./api.js";
import { escapeHtml } from "./editor.js";
import { drawGraspMarks, loadImage } from "./overlay.js";
import { fmt } from "./state.js";

const BOX = "#ffd400";
const TRUE = "#20d040";
const ESTIMATE = "#ff2020";
const TRUE_RING_PX = 10; // radius of the true handle's ring [px of the kept image]

const translation = (X) => (X ? [X[0][3], X[1][3], X[2][3]] : null);
const vec = (p) => (p ? p.map((v) => fmt(v, 3)).join(", ") : "—");

/** The image with the box and the two marks drawn (pixels of the kept image). */
function drawFrame(canvas, img, f) {
  const ctx = canvas.getContext("2d");
  canvas.width = f.width;
  canvas.height = f.height;
  if (!img) {
    ctx.fillStyle = "#222";
    ctx.fillRect(0, 0, canvas.width, canvas.height);
    ctx.fillStyle = "#aaa";
    ctx.fillText("image unavailable", 10, 20);
    canvas.dataset.drawn = "0";
    return;
  }
  ctx.drawImage(img, 0, 0, f.width, f.height);
  if (f.box_xyxy) {
    const [x0, y0, x1, y1] = f.box_xyxy;
    ctx.strokeStyle = BOX;
    ctx.lineWidth = 2;
    ctx.strokeRect(x0, y0, x1 - x0, y1 - y0);
    ctx.fillStyle = BOX;
    ctx.font = "11px sans-serif";
    ctx.fillText(`${f.box_source ?? "detector"} box`, x0, Math.max(11, y0 - 3));
  }
  if (f.uv_true) { // a ring, so the estimate's cross stays visible inside it when the two agree
    ctx.strokeStyle = TRUE;
    ctx.lineWidth = 2;
    ctx.beginPath();
    ctx.arc(f.uv_true[0], f.uv_true[1], TRUE_RING_PX, 0, 2 * Math.PI);
    ctx.stroke();
  }
  drawGraspMarks(ctx, [[f.uv_estimate, ESTIMATE]], (uv) => uv, f.width);
  canvas.dataset.drawn = "1";
  canvas.dataset.hasBox = f.box_xyxy ? "1" : "0";
}

function captionHtml(f) {
  const found = f.found ? "found" : `not found — ${escapeHtml(f.reason || "")}`;
  const score = f.box_score == null ? "—" : fmt(f.box_score, 2);
  const sigma = f.sigma_p_m == null ? "—" : fmt(1000 * f.sigma_p_m, 1);
  return `<table class="data frame-table">
    <tbody>
      <tr><th>${escapeHtml(f.stage)} at t = ${fmt(f.t_s, 2)} s</th><td class="frame-found">${found}</td></tr>
      <tr><th>box source / score</th><td class="frame-source">${escapeHtml(f.box_source ?? "—")} / ${score}</td></tr>
      <tr><th>error (as the robot sees)</th><td class="num frame-error">${fmt(f.error_mm, 1)} mm</td></tr>
      <tr><th>error in W</th><td class="num">${fmt(f.error_in_W_mm, 1)} mm</td></tr>
      <tr><th>σ (1-σ position)</th><td class="num">${sigma} mm</td></tr>
      <tr><th>estimate p_WH</th><td class="num">${vec(translation(f.X_WH))} m</td></tr>
      <tr><th>true p_WH</th><td class="num">${vec(translation(f.X_WH_true))} m</td></tr>
    </tbody></table>`;
}

/** Show trial `trialId`'s frames in `box` (emptied first); resolves to the number shown. */
export async function showTrialFrames(box, trialId) {
  box.hidden = false;
  box.dataset.trialId = trialId;
  box.dataset.frames = "";
  const head = document.createElement("h4");
  head.textContent = `What the robot saw (trial #${trialId})`;
  box.replaceChildren(head);
  const r = await api.trialFrames(trialId);
  if (box.dataset.trialId !== String(trialId)) return 0; // another trial took over
  if (!r.ok) {
    box.appendChild(Object.assign(document.createElement("p"), { className: "muted", textContent: `No frames: ${r.reason}` }));
    box.dataset.frames = "0";
    return 0;
  }
  if (!r.body.length) {
    box.appendChild(Object.assign(document.createElement("p"), {
      className: "muted", textContent: "No frames: this trial did not look (prior or oracle mode, or recorded before frames were kept)." }));
    box.dataset.frames = "0";
    return 0;
  }
  const legend = document.createElement("p");
  legend.className = "hint";
  legend.innerHTML = `<span style="color:${BOX}">■</span> box · <span style="color:${TRUE}">○</span> true handle · `
    + `<span style="color:${ESTIMATE}">+</span> estimate (as the camera saw it)`;
  box.appendChild(legend);
  const images = await Promise.all(r.body.map((f) => loadImage(f.image_url)));
  if (box.dataset.trialId !== String(trialId)) return 0;
  r.body.forEach((f, i) => {
    const fig = document.createElement("figure");
    fig.className = "trial-frame";
    fig.dataset.index = f.index;
    fig.dataset.stage = f.stage;
    const canvas = document.createElement("canvas");
    drawFrame(canvas, images[i], f);
    fig.appendChild(canvas);
    fig.insertAdjacentHTML("beforeend", captionHtml(f));
    box.appendChild(fig);
  });
  box.dataset.frames = String(r.body.length);
  return r.body.length;
}
