// Detections tab, "Add a capture": drop or pick files and they go to the API as it takes them
//   .npz                               POST /api/captures            (file)
//   colour PNG/JPEG + 16-bit depth PNG POST /api/captures/png        (color, depth, intrinsics JSON)
//   .bag / .db3 / .mcap / .zip (ROS)   POST /api/captures/rosbag/topics, then /api/captures/rosbag
// with upload progress (XMLHttpRequest), the API's reason beside the file's name when it refuses, and
// the new capture selected when it is stored. A file over the server's body limit (GET /api/health:
// max_upload_mb) is refused here, before a byte is sent. "Keep the latest frame" stores a streaming
// robot's latest frame as a capture (POST /api/robots/{id}/captures).

import { api, upload } from "./api.js";
import { refusedOutcome, showOutcomeMsg } from "./outcome.js";
import { on, state } from "./state.js";

const $ = (id) => document.getElementById(id);
const BAG_EXT = /\.(bag|db3|mcap|zip)$/i;
const IMAGE_EXT = /\.(png|jpe?g)$/i;
let onStored = null; // (capture) => select it
let pending = { color: null, depth: null, intrinsics: null, bag: null };

/** The server's request-body limit [bytes], from /api/health (null before health answered). */
export function uploadLimitBytes() {
  const mb = state.health && state.health.max_upload_mb;
  return mb ? Math.floor(mb * 2 ** 20) : null;
}

function mb(bytes) { return `${(bytes / 2 ** 20).toFixed(bytes < 2 ** 20 ? 2 : 1)} MB`; }

export function initUpload(selectCapture) {
  onStored = selectCapture;
  const drop = $("capture-drop");
  for (const ev of ["dragenter", "dragover"]) drop.addEventListener(ev, (e) => { e.preventDefault(); drop.classList.add("over"); });
  for (const ev of ["dragleave", "drop"]) drop.addEventListener(ev, () => drop.classList.remove("over"));
  drop.addEventListener("drop", (e) => { e.preventDefault(); addFiles([...e.dataTransfer.files]); });
  $("capture-file").addEventListener("change", (e) => { addFiles([...e.target.files]); e.target.value = ""; });
  $("png-upload").addEventListener("click", () => uploadPngPair());
  $("bag-upload").addEventListener("click", () => uploadBag());
  $("keep-frame").addEventListener("click", () => keepLiveFrame());
  on("robots", renderRobotSelect);
  on("health", () => { const n = uploadLimitBytes(); $("upload-limit").textContent = n ? mb(n) : "—"; });
}

function renderRobotSelect(robots) {
  const sel = $("keep-robot");
  const keep = sel.value;
  sel.replaceChildren(...robots.map((r) => new Option(`${r.name} (#${r.id})`, r.id)));
  if (keep && robots.some((r) => String(r.id) === keep)) sel.value = keep;
  $("keep-frame").disabled = !robots.length;
}

/** One row in the upload list: name, progress, then what the API said. Returns its parts. */
function uploadRow(name, bytes) {
  const li = document.createElement("li");
  li.className = "upload";
  li.innerHTML = `<span class="name"></span><progress max="1" value="0"></progress><span class="status muted"></span>`;
  li.querySelector(".name").textContent = `${name} (${mb(bytes)})`;
  li.dataset.file = name;
  li.dataset.progressEvents = "0";
  $("upload-list").prepend(li);
  return {
    li,
    progress(loaded, total) {
      const bar = li.querySelector("progress");
      bar.value = total ? loaded / total : 0;
      li.dataset.progressEvents = String(Number(li.dataset.progressEvents) + 1);
      li.querySelector(".status").textContent = total ? `${Math.round((100 * loaded) / total)} %` : `${mb(loaded)}`;
    },
    done(o) {
      li.dataset.outcome = o.kind;
      const status = li.querySelector(".status");
      showOutcomeMsg(status, o);
      status.classList.add("status");
    },
  };
}

/** Refused here, before sending: over the server's limit. True when it was. */
function overLimit(row, bytes) {
  const limit = uploadLimitBytes();
  if (limit == null || bytes <= limit) return false;
  row.done(refusedOutcome("Not sent", 0, `${mb(bytes)} is over the server's upload limit of ${mb(limit)} (max_upload_mb)`));
  row.li.querySelector("progress").remove();
  return true;
}

async function send(row, path, form, bytes) {
  if (overLimit(row, bytes)) return null;
  const r = await upload(path, form, (loaded, total) => row.progress(loaded, total));
  if (!r.ok) { row.done(refusedOutcome("Not stored", r.status, r.reason)); return null; }
  return r.body;
}

async function stored(row, capture) {
  row.progress(1, 1);
  row.done({ kind: "passed", label: "Stored", text: `capture #${capture.id}: ${capture.n_frames} frame(s), ${capture.width}×${capture.height}` });
  row.li.dataset.captureId = capture.id;
  if (onStored) await onStored(capture.id);
}

/** Read a PNG's bit depth and colour type (IHDR): a 16-bit grey PNG is a depth image. */
async function pngKind(file) {
  const head = new Uint8Array(await file.slice(0, 26).arrayBuffer());
  const isPng = head.length >= 26 && head[0] === 0x89 && head[1] === 0x50 && head[2] === 0x4e && head[3] === 0x47;
  if (!isPng) return "color";
  return head[24] === 16 && head[25] === 0 ? "depth" : "color";
}

export async function addFiles(files) {
  for (const file of files) {
    if (/\.npz$/i.test(file.name)) await uploadNpz(file);
    else if (BAG_EXT.test(file.name)) await listBagTopics(file);
    else if (/\.json$/i.test(file.name)) pending.intrinsics = file;
    else if (IMAGE_EXT.test(file.name)) pending[(await pngKind(file)) === "depth" ? "depth" : "color"] = file;
    else {
      const row = uploadRow(file.name, file.size);
      row.done(refusedOutcome("Not sent", 0, "not a capture file the API takes (.npz, PNG colour + 16-bit depth PNG, .bag, .db3, .mcap, .zip)"));
    }
  }
  if (pending.intrinsics) $("png-intrinsics").value = await pending.intrinsics.text();
  showPngPair();
  if (pending.color && pending.depth && pending.intrinsics) await uploadPngPair();
}

async function uploadNpz(file) {
  const row = uploadRow(file.name, file.size);
  const form = new FormData();
  form.append("file", file, file.name);
  const capture = await send(row, "/api/captures", form, file.size);
  if (capture) await stored(row, capture);
}

function showPngPair() {
  const box = $("png-pair");
  box.hidden = !(pending.color || pending.depth);
  $("png-color-name").textContent = pending.color ? pending.color.name : "— (drop the colour PNG/JPEG)";
  $("png-depth-name").textContent = pending.depth ? pending.depth.name : "— (drop the 16-bit depth PNG)";
  $("png-upload").disabled = !(pending.color && pending.depth);
}

async function uploadPngPair() {
  const { color, depth } = pending;
  if (!color || !depth) return;
  const row = uploadRow(`${color.name} + ${depth.name}`, color.size + depth.size);
  const form = new FormData();
  form.append("color", color, color.name);
  form.append("depth", depth, depth.name);
  form.append("intrinsics", $("png-intrinsics").value);
  pending = { ...pending, color: null, depth: null, intrinsics: null };
  showPngPair();
  const capture = await send(row, "/api/captures/png", form, color.size + depth.size);
  if (capture) await stored(row, capture);
}

async function listBagTopics(file) {
  const row = uploadRow(file.name, file.size);
  const form = new FormData();
  form.append("file", file, file.name);
  const topics = await send(row, "/api/captures/rosbag/topics", form, file.size);
  if (!topics) return;
  row.done({ kind: "pending", label: "Read", text: `${topics.topics.length} topics: pick colour, depth and camera_info below` });
  pending.bag = { file, row };
  for (const key of ["color_topic", "depth_topic", "info_topic"]) {
    const sel = $("bag-pair").querySelector(`[name=${key}]`);
    sel.replaceChildren(...topics.topics.map((t) => new Option(`${t.topic} (${t.msgtype}, ${t.count})`, t.topic)));
    if (topics.suggested[key]) sel.value = topics.suggested[key];
  }
  $("bag-name").textContent = file.name;
  $("bag-pair").hidden = false;
}

async function uploadBag() {
  if (!pending.bag) return;
  const { file } = pending.bag;
  const row = uploadRow(file.name, file.size);
  const form = new FormData();
  form.append("file", file, file.name);
  for (const key of ["color_topic", "depth_topic", "info_topic"]) form.append(key, $("bag-pair").querySelector(`[name=${key}]`).value);
  const capture = await send(row, "/api/captures/rosbag", form, file.size);
  if (capture) { pending.bag = null; $("bag-pair").hidden = true; await stored(row, capture); }
}

/** Keep the picked robot's latest live frame as a capture; select it. Returns the capture or null. */
export async function keepLiveFrame(robotId = $("keep-robot").value, msgEl = $("keep-msg")) {
  if (!robotId) { showOutcomeMsg(msgEl, refusedOutcome("Not kept", 0, "no robot")); return null; }
  const r = await api.keepLiveFrame(Number(robotId));
  if (!r.ok) { showOutcomeMsg(msgEl, refusedOutcome("Not kept", r.status, r.reason)); return null; }
  showOutcomeMsg(msgEl, { kind: "passed", label: "Kept", text: `capture #${r.body.id} “${r.body.name}”` });
  if (onStored) await onStored(r.body.id);
  return r.body;
}
