// Map & doors tab: the map canvas, door placement by two clicks (hinge, latch), the door form with
// live validation, save with optimistic locking (409 shown plainly), ROS map import / export.

import { api } from "./api.js";
import { buildSpec, FACE_KEYS, HANDLE_DEFAULTS, valuesFromSpec } from "./door_form.js";
import { doorPoseFromClicks, REQUIRED_DIMS, validateDoorSpec } from "./geometry.js";
import { drawDoor, MapCanvas } from "./map_canvas.js";
import { banner, doorById, emit, on, refreshDoors, refreshMaps, setMsg, state } from "./state.js";

const SNAP_RADIUS_M = 0.3;

let view;
let form;
let editing = null; // {id, version} of the door in the form, null for a new door
let storedX_DH = {};
let placing = null; // null | {stage: "hinge"|"latch", hinge}
let hover = null;

const $ = (id) => document.getElementById(id);

export function initEditor() {
  view = new MapCanvas($("map-canvas"));
  form = $("door-form");
  view.overlays.push(drawOverlay);
  view.onClick = onMapClick;
  view.onHover = (p) => {
    hover = p;
    $("cursor").textContent = `x ${p[0].toFixed(3)} m, y ${p[1].toFixed(3)} m`;
    if (placing) view.draw();
  };
  $("place-door").addEventListener("click", () => startPlacing());
  $("zoom-in").addEventListener("click", () => view.zoomBy(1.25));
  $("zoom-out").addEventListener("click", () => view.zoomBy(0.8));
  $("zoom-fit").addEventListener("click", () => { view.fit(); view.draw(); });
  $("door-new").addEventListener("click", () => newDoor());
  $("door-delete").addEventListener("click", () => deleteDoor());
  form.addEventListener("input", (e) => onFormInput(e));
  form.addEventListener("change", (e) => onFormInput(e));
  form.addEventListener("submit", (e) => { e.preventDefault(); saveDoor(); });
  $("map-import").addEventListener("submit", (e) => { e.preventDefault(); importMap(e.target); });
  for (const face of ["+y", "-y"]) {
    const key = FACE_KEYS[face];
    form.elements[`${key}_type`].addEventListener("change", () => applyTypeDefaults(face));
  }
  on("map", (map) => loadMap(map));
  on("doors", () => { renderDoorList(); view.draw(); });
  newDoor();
}

async function loadMap(map) {
  $("export-pgm").href = map ? `/api/maps/${map.id}/export?format=pgm` : "#";
  $("export-png").href = map ? `/api/maps/${map.id}/export?format=png` : "#";
  try {
    await view.setMap(map, map ? `/api/maps/${map.id}/image.png` : null);
  } catch (err) {
    banner(err.message);
  }
}

// ------------------------------------------------------------------ placement
function startPlacing() {
  if (!state.map) { banner("Import or select a map first."); return; }
  placing = { stage: "hinge", hinge: null };
  $("place-door").classList.add("active");
  $("place-hint").textContent = "Click the hinge point on a wall";
  if (editing) newDoor(false);
}

function snap(p) {
  if (!$("snap").checked) return { point: p, snapped: false };
  const hit = view.nearestWall(p, SNAP_RADIUS_M);
  return hit ? { point: hit.point, snapped: true } : { point: p, snapped: false };
}

function onMapClick(p_W) {
  if (placing) {
    const { point, snapped } = snap(p_W);
    if (placing.stage === "hinge") {
      placing = { stage: "latch", hinge: point, hingeSnapped: snapped };
      $("place-hint").textContent = "Click the latch point on the wall across the doorway";
    } else {
      let pose;
      try {
        pose = doorPoseFromClicks(placing.hinge, point);
      } catch (err) {
        $("place-hint").textContent = err.message;
        return;
      }
      const warn = !placing.hingeSnapped || !snapped ? " (a point was not near a wall: check it)" : "";
      placing = null;
      $("place-door").classList.remove("active");
      $("place-hint").textContent = `Door placed: width ${pose.width.toFixed(3)} m${warn}`;
      const yaw = (Math.atan2(pose.X_WD[1][0], pose.X_WD[0][0]) * 180) / Math.PI;
      setField("hinge_x", round3(pose.X_WD[0][3]));
      setField("hinge_y", round3(pose.X_WD[1][3]));
      setField("yaw_deg", Math.round(yaw * 100) / 100);
      setField("width", round3(pose.width));
      for (const face of ["+y", "-y"]) markTouched(face);
      showErrors();
      refreshPreview();
    }
    view.draw();
    return;
  }
  // not placing: select the door under the cursor
  const hit = state.doors.find((d) => pointInDoor(p_W, d.spec));
  if (hit) selectDoor(hit.id);
}

function pointInDoor(p, spec) {
  const X = spec.X_WD;
  const dx = p[0] - X[0][3];
  const dy = p[1] - X[1][3];
  const x = X[0][0] * dx + X[1][0] * dy;
  const y = X[0][1] * dx + X[1][1] * dy;
  return x >= -0.05 && x <= spec.width + 0.05 && Math.abs(y) <= Math.max(0.12, spec.thickness);
}

function round3(v) { return Math.round(v * 1000) / 1000; }

// ------------------------------------------------------------------ form
function setField(name, value) { form.elements[name].value = value; }

function readValues() {
  const el = form.elements;
  const values = {
    name: el.name.value, swing: el.swing.value, hinge_x: num(el.hinge_x), hinge_y: num(el.hinge_y),
    yaw_deg: num(el.yaw_deg), width: num(el.width), height: num(el.height), thickness: num(el.thickness), handles: {},
  };
  for (const face of ["+y", "-y"]) {
    const k = FACE_KEYS[face];
    values.handles[face] = {
      on: el[`${k}_on`].checked, type: el[`${k}_type`].value, height: num(el[`${k}_height`]),
      latch_offset: num(el[`${k}_latch_offset`]), length: num(el[`${k}_length`]), radius: num(el[`${k}_radius`]),
      standoff: num(el[`${k}_standoff`]), touched: form.dataset[`${k}Touched`] === "1",
    };
  }
  return values;
}

function num(input) { return input.value === "" ? null : Number(input.value); }

function writeValues(values) {
  for (const key of ["name", "swing", "hinge_x", "hinge_y", "yaw_deg", "width", "height", "thickness"])
    setField(key, typeof values[key] === "number" ? round6(values[key]) : values[key]);
  for (const face of ["+y", "-y"]) {
    const k = FACE_KEYS[face];
    const h = values.handles[face];
    form.elements[`${k}_on`].checked = h.on;
    form.elements[`${k}_type`].value = h.type;
    for (const f of ["height", "latch_offset", "length", "radius", "standoff"]) setField(`${k}_${f}`, round6(h[f]));
    form.dataset[`${k}Touched`] = h.touched ? "1" : "0";
  }
}

function round6(v) { return v == null ? "" : Math.round(v * 1e6) / 1e6; }

function markTouched(face) { form.dataset[`${FACE_KEYS[face]}Touched`] = "1"; }

function applyTypeDefaults(face) {
  const k = FACE_KEYS[face];
  const d = HANDLE_DEFAULTS[form.elements[`${k}_type`].value];
  for (const f of ["height", "latch_offset", "length", "radius", "standoff"]) setField(`${k}_${f}`, d[f]);
  markTouched(face);
  refreshPreview();
}

function onFormInput(e) {
  const name = e.target.name || "";
  showErrors(); // the user typed or picked: from now on say what is wrong
  const m = name.match(/^(py|ny)_/);
  if (m) markTouched(m[1] === "py" ? "+y" : "-y");
  if (name === "width" || name === "thickness") for (const face of ["+y", "-y"]) markTouched(face);
  refreshPreview();
}

/** The spec the form describes now, and its validation messages. */
export function currentSpec() {
  const values = readValues();
  const spec = buildSpec(values, storedX_DH);
  return { spec, errors: validateDoorSpec(spec) };
}

// Errors are shown once the user has typed in the form, placed a door or pressed Save (never on the
// empty form a new door opens with): form.dataset.showErrors.
function showErrors(on = true) { form.dataset.showErrors = on ? "1" : "0"; }

function refreshPreview() {
  const { spec, errors } = currentSpec();
  const shown = form.dataset.showErrors === "1" ? errors : [];
  const list = $("door-errors");
  list.replaceChildren(...shown.map((e) => Object.assign(document.createElement("li"), { textContent: e })));
  $("door-save").disabled = shown.length > 0;
  for (const face of ["+y", "-y"]) {
    const h = spec.handles.find((x) => x.face === face);
    const k = FACE_KEYS[face];
    const type = form.elements[`${k}_type`].value;
    form.elements[`${k}_length`].disabled = !REQUIRED_DIMS[type].includes("length");
    $(`${k}_xdh`).textContent = h ? h.X_DH.slice(0, 3).map((r) => r.map((v) => v.toFixed(2).padStart(5)).join(" ")).join("\n") : "";
  }
  view.draw();
  emit("preview", spec);
}

function newDoor(resetPlacing = true) {
  editing = null;
  storedX_DH = {};
  $("door-form-title").textContent = "New door";
  $("door-delete").disabled = true;
  const n = state.doors.length + 1;
  writeValues({
    name: `door-${n}`, swing: "ccw", hinge_x: "", hinge_y: "", yaw_deg: 0, width: "", height: 2.1, thickness: 0.04,
    handles: {
      "+y": { on: true, type: "lever", ...HANDLE_DEFAULTS.lever, touched: true },
      "-y": { on: false, type: "lever", ...HANDLE_DEFAULTS.lever, touched: true },
    },
  });
  setMsg($("door-msg"), "Click “Place door”, then the hinge and the latch point on the map.");
  showErrors(false);
  if (resetPlacing) { placing = null; $("place-door").classList.remove("active"); }
  state.selectedDoorId = null;
  renderDoorList();
  refreshPreview();
}

export function selectDoor(id) {
  const door = doorById(id);
  if (!door) return;
  editing = { id: door.id, version: door.version };
  storedX_DH = Object.fromEntries((door.spec.handles || []).map((h) => [h.face, h.X_DH]));
  state.selectedDoorId = door.id;
  $("door-form-title").textContent = `Door ${door.id} “${door.name}” (version ${door.version})`;
  $("door-delete").disabled = false;
  writeValues(valuesFromSpec(door.spec));
  setMsg($("door-msg"), "");
  showErrors(false);
  renderDoorList();
  refreshPreview();
  emit("door-selected", door);
}

async function saveDoor() {
  const { spec, errors } = currentSpec();
  if (errors.length) { showErrors(); refreshPreview(); return; }
  if (!editing && !state.mapId) { setMsg($("door-msg"), "Select a map first.", "bad"); return; }
  const r = editing ? await api.updateDoor(editing.id, spec, editing.version) : await api.createDoor(state.mapId, spec);
  if (r.ok) {
    banner("");
    setMsg($("door-msg"), `Saved door ${r.body.id} (version ${r.body.version}).`, "ok");
    await refreshDoors();
    selectDoor(r.body.id);
    setMsg($("door-msg"), `Saved door ${r.body.id} (version ${r.body.version}).`, "ok");
  } else if (r.status === 409) {
    const msg = `Not saved — door ${editing.id} was changed by someone else since you opened version ${editing.version}. `
      + "Your edits are still in the form. Reload the door to see the other change, then redo yours.";
    setMsg($("door-msg"), msg, "bad");
    banner(`Version conflict (409): ${r.reason}`);
    showReload();
  } else {
    setMsg($("door-msg"), `Not saved (${r.status}): ${r.reason}`, "bad");
    const list = $("door-errors");
    list.appendChild(Object.assign(document.createElement("li"), { textContent: `API: ${r.reason}` }));
  }
}

function showReload() {
  const msg = $("door-msg");
  const b = Object.assign(document.createElement("button"), { type: "button", textContent: "Reload door from server" });
  b.addEventListener("click", async () => {
    const id = editing.id;
    await refreshDoors();
    banner("");
    selectDoor(id);
    setMsg($("door-msg"), `Reloaded version ${doorById(id)?.version}.`, "ok");
  });
  msg.appendChild(document.createTextNode(" "));
  msg.appendChild(b);
}

async function deleteDoor() {
  if (!editing) return;
  const r = await api.deleteDoor(editing.id, editing.version);
  if (r.ok) {
    await refreshDoors();
    newDoor();
    setMsg($("door-msg"), "Door deleted.", "ok");
  } else {
    setMsg($("door-msg"), `Not deleted (${r.status}): ${r.reason}`, "bad");
  }
}

function renderDoorList() {
  const ul = $("door-list");
  ul.replaceChildren(...state.doors.map((d) => {
    const li = document.createElement("li");
    li.dataset.doorId = d.id;
    li.classList.toggle("selected", d.id === state.selectedDoorId);
    const faces = (d.spec.handles || []).map((h) => `${h.face} ${h.type}`).join(", ");
    li.innerHTML = `<span>${escapeHtml(d.name)}</span><span class="muted">w ${d.spec.width.toFixed(2)} m · ${d.spec.swing} · ${escapeHtml(faces)} · v${d.version}</span>`;
    li.addEventListener("click", () => selectDoor(d.id));
    return li;
  }));
  if (!state.doors.length) ul.innerHTML = '<li class="muted">no doors on this map yet</li>';
}

export function escapeHtml(s) {
  return String(s).replace(/[&<>"']/g, (c) => ({ "&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;", "'": "&#39;" })[c]);
}

function drawOverlay(ctx, v) {
  for (const d of state.doors) if (d.id !== editing?.id) drawDoor(ctx, v, d.spec);
  const { spec, errors } = currentSpec();
  const placed = Number.isFinite(spec.X_WD[0][3]) && Number.isFinite(spec.X_WD[1][3]) && spec.width > 0;
  if (placed && form.elements.hinge_x.value !== "") {
    drawDoor(ctx, v, spec, { selected: true, color: errors.length ? "#e66" : "#f0a040" });
  }
  if (placing && placing.stage === "latch") {
    const a = v.worldToScreen(placing.hinge);
    ctx.fillStyle = "#c21";
    ctx.beginPath();
    ctx.arc(a[0], a[1], 5, 0, 2 * Math.PI);
    ctx.fill();
    if (hover) {
      const b = v.worldToScreen(snap(hover).point);
      ctx.strokeStyle = "#c21";
      ctx.setLineDash([4, 3]);
      ctx.beginPath();
      ctx.moveTo(a[0], a[1]);
      ctx.lineTo(b[0], b[1]);
      ctx.stroke();
      ctx.setLineDash([]);
    }
  }
  if (placing && hover) {
    const s = snap(hover);
    if (s.snapped) {
      const b = v.worldToScreen(s.point);
      ctx.strokeStyle = "#0a7";
      ctx.lineWidth = 2;
      ctx.beginPath();
      ctx.arc(b[0], b[1], 6, 0, 2 * Math.PI);
      ctx.stroke();
    }
  }
}

async function importMap(formEl) {
  const data = new FormData();
  const yaml = formEl.elements.yaml.files[0];
  const image = formEl.elements.image.files[0];
  if (!yaml || !image) { setMsg($("map-io-msg"), "Choose the YAML and its image.", "bad"); return; }
  data.append("yaml", yaml);
  data.append("image", image);
  if (formEl.elements.walls.files[0]) data.append("walls", formEl.elements.walls.files[0]);
  if (formEl.elements.name.value.trim()) data.append("name", formEl.elements.name.value.trim());
  const r = await api.importMap(data);
  if (r.ok) {
    setMsg($("map-io-msg"), `Imported map ${r.body.id} “${r.body.name}” (${r.body.width_px}×${r.body.height_px} cells, ${r.body.resolution_m} m).`, "ok");
    await refreshMaps(r.body.id);
  } else {
    setMsg($("map-io-msg"), `Not imported (${r.status}): ${r.reason}`, "bad");
  }
}

export function editorView() { return view; }
