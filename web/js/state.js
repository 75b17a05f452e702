// Shared console state and a tiny change notifier.

import { api } from "./api.js";

const listeners = new Map();

export const state = {
  health: null,
  maps: [],
  mapId: null,
  map: null,
  doors: [],
  selectedDoorId: null,
  robots: [], // RobotPublic, from /api/robots (refreshRobots)
};

export function on(event, fn) {
  if (!listeners.has(event)) listeners.set(event, []);
  listeners.get(event).push(fn);
}

export function emit(event, data) {
  for (const fn of listeners.get(event) || []) fn(data);
}

export function doorById(id) {
  return state.doors.find((d) => d.id === id) || null;
}

export async function refreshDoors() {
  const r = await api.doors(state.mapId);
  state.doors = r.ok ? r.body : [];
  emit("doors", state.doors);
  return r;
}

export async function refreshRobots() {
  const r = await api.robots();
  if (r.ok) { state.robots = r.body; emit("robots", state.robots); }
  return r;
}

export function robotById(id) {
  return state.robots.find((r) => r.id === Number(id)) || null;
}

export async function refreshMaps(selectId) {
  const r = await api.maps();
  state.maps = r.ok ? r.body : [];
  emit("maps", state.maps);
  const want = selectId ?? state.mapId ?? (state.maps[0] ? state.maps[0].id : null);
  await selectMap(want);
  return r;
}

export async function selectMap(id) {
  state.mapId = id == null ? null : Number(id);
  state.map = state.maps.find((m) => m.id === state.mapId) || null;
  emit("map", state.map);
  await refreshDoors();
}

/** Show a message in the banner under the header; kind "bad" | "ok". */
export function banner(text, kind = "bad") {
  const el = document.getElementById("banner");
  if (!text) { el.classList.add("hidden"); return; }
  el.textContent = text;
  el.classList.toggle("ok", kind === "ok");
  el.classList.remove("hidden");
}

export function setMsg(el, text, kind = "") {
  el.textContent = text || "";
  el.className = `msg ${kind}`;
}

export function fmt(v, digits = 3) {
  return v == null || Number.isNaN(v) ? "—" : Number(v).toFixed(digits);
}

/** A link that downloads an item as an MCAP recording (Foxglove's schemas; opens in Foxglove or
 * Lichtblick). kind: "captures" | "detections" | "plans" | "trials". A click on it does not select its list row. */
export function recordingLink(kind, id) {
  const a = document.createElement("a");
  a.className = "mcap";
  a.href = `/api/${kind}/${id}/recording.mcap`;
  a.download = `${kind.replace(/s$/, "")}-${id}.mcap`;
  a.textContent = "MCAP";
  a.title = "download as an MCAP recording (Foxglove, Lichtblick)";
  a.addEventListener("click", (e) => e.stopPropagation());
  return a;
}
