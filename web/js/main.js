// Console entry point: header (map picker, token, health), tabs, and wiring of the four pages.

import { api, getToken, setToken } from "./api.js";
import { initDetections, refreshCaptures } from "./detections.js";
import { currentSpec, editorView, initEditor } from "./editor.js";
import { initLive } from "./live.js";
import { initPlan, planView, setViserUrl, showViser } from "./plan.js";
import { emit, on, refreshDoors, refreshMaps, refreshRobots, robotById, selectMap, state } from "./state.js";

const $ = (id) => document.getElementById(id);

function showTab(name) {
  for (const b of document.querySelectorAll("#tabs button")) b.classList.toggle("active", b.dataset.tab === name);
  for (const s of document.querySelectorAll(".tab")) s.classList.toggle("active", s.id === `tab-${name}`);
  if (name === "detect") refreshCaptures();
  if (name === "plan") showViser();
  location.hash = name;
  emit("tab", name);
}

async function loadHealth() {
  const r = await api.health();
  if (!r.ok) { $("health").textContent = `API: ${r.reason}`; return; }
  state.health = r.body;
  emit("health", r.body);
  const h = r.body;
  $("health").textContent = `API ${h.status} · ${h.database}${h.auth_required ? " · writes need a token" : ""}`;
  const v = h.viser || {};
  if (v.enabled && v.port) setViserUrl(`${location.protocol}//${location.hostname}:${v.port}/`, "");
  else setViserUrl(null, "3D view disabled on this server (DOORKIT_VISER_ENABLED=false).");
  const f = h.foxglove || {};
  $("foxglove-note").textContent = f.enabled
    ? `Foxglove: open a Foxglove WebSocket connection to ws://${location.hostname}:${f.port} for the same view.`
    : "Foxglove live view off (doorkit serve --foxglove-port P); every capture, detection and plan downloads as MCAP.";
}

let robotsTimer = null;
function refreshRobotsSoon() { // a robot this console has not listed yet: once, not per event
  if (robotsTimer == null) robotsTimer = setTimeout(() => { robotsTimer = null; refreshRobots(); }, 300);
}

async function main() {
  for (const b of document.querySelectorAll("#tabs button")) b.addEventListener("click", () => showTab(b.dataset.tab));
  $("token").value = getToken();
  $("token").addEventListener("change", (e) => setToken(e.target.value.trim()));
  $("map-select").addEventListener("change", (e) => selectMap(e.target.value === "" ? null : e.target.value));
  on("maps", (maps) => {
    const sel = $("map-select");
    sel.replaceChildren(new Option("(none)", ""), ...maps.map((m) => new Option(`#${m.id} ${m.name}`, m.id)));
  });
  on("map", (map) => { $("map-select").value = map ? String(map.id) : ""; });
  initEditor();
  initPlan();
  initDetections();
  initLive((kind, p) => {
    // keep the lists in step with changes made elsewhere (another console, the viser drag, apply)
    if (kind === "door.changed" && (p.map_id == null || p.map_id === state.mapId)) refreshDoors();
    if (kind === "map.changed" && p.action !== "updated") refreshMaps();
    if (kind === "capture.created") refreshCaptures();
    if (kind === "robot.state" && p.robot_id != null && !p.trial_id && !robotById(p.robot_id)) refreshRobotsSoon();
  });
  await loadHealth();
  await refreshMaps();
  await refreshRobots();
  const tab = location.hash.replace("#", "");
  if (["map", "plan", "detect", "live"].includes(tab)) showTab(tab);
  // for scripted checks (tests/web): the live state and the map view's transforms
  window.doorkitConsole = { state, editorView, currentSpec, planView };
  document.body.dataset.ready = "1";
}

main();
