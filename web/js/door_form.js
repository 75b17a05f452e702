// Door form <-> contract door spec (no DOM). The form edits the door by its hinge point, yaw and
// width (what two clicks give) and each face's handle by height / latch offset / dimensions, from
// which makeX_DH builds the canonical X_DH. A handle whose placement the user has not touched keeps
// its stored X_DH (it may have been refined by a detection).

import { handlePlacementFromX_DH, makeX_DH, REQUIRED_DIMS } from "./geometry.js";

export const HANDLE_DEFAULTS = {
  lever: { height: 1.0, latch_offset: 0.07, length: 0.13, radius: 0.01, standoff: 0.06 },
  knob: { height: 0.95, latch_offset: 0.07, length: 0.0, radius: 0.03, standoff: 0.06 },
  pull_bar: { height: 1.05, latch_offset: 0.08, length: 0.3, radius: 0.015, standoff: 0.06 },
  push_bar: { height: 1.0, latch_offset: 0.1, length: 0.6, radius: 0.02, standoff: 0.07 },
};

export const FACE_KEYS = { "+y": "py", "-y": "ny" };

function round(v, d = 6) {
  const k = 10 ** d;
  return Math.round(v * k) / k;
}

/** values: {name, swing, hinge_x, hinge_y, yaw_deg, width, height, thickness,
 *  handles: {"+y": {on, type, height, latch_offset, length, radius, standoff, touched}, "-y": {...}}}
 *  stored: {"+y": X_DH, ...} kept for untouched handles. Returns the contract door spec. */
export function buildSpec(values, stored = {}) {
  const yaw = (Number(values.yaw_deg) * Math.PI) / 180;
  const c = round(Math.cos(yaw), 12);
  const s = round(Math.sin(yaw), 12);
  const X_WD = [[c, -s, 0, Number(values.hinge_x)], [s, c, 0, Number(values.hinge_y)], [0, 0, 1, 0], [0, 0, 0, 1]];
  const spec = {
    name: String(values.name ?? "").trim(),
    width: Number(values.width),
    height: Number(values.height),
    thickness: Number(values.thickness),
    swing: values.swing,
    X_WD,
    handles: [],
  };
  for (const face of ["+y", "-y"]) {
    const h = values.handles[face];
    if (!h || !h.on) continue;
    const handle = { face, type: h.type };
    for (const k of REQUIRED_DIMS[h.type]) handle[k] = Number(h[k]);
    const useStored = !h.touched && stored[face];
    handle.X_DH = useStored
      ? stored[face]
      : makeX_DH({ width: spec.width, thickness: spec.thickness, face, handle_type: h.type,
        height: Number(h.height), latch_offset: Number(h.latch_offset), standoff: Number(h.standoff),
        length: REQUIRED_DIMS[h.type].includes("length") ? Number(h.length) : 0.0 });
    spec.handles.push(handle);
  }
  return spec;
}

/** The form values for a stored spec (inverse of buildSpec for canonical handles). */
export function valuesFromSpec(spec) {
  const X = spec.X_WD;
  const values = {
    name: spec.name, swing: spec.swing, width: spec.width, height: spec.height, thickness: spec.thickness,
    hinge_x: X[0][3], hinge_y: X[1][3], yaw_deg: (Math.atan2(X[1][0], X[0][0]) * 180) / Math.PI,
    handles: {},
  };
  for (const face of ["+y", "-y"]) {
    const h = (spec.handles || []).find((x) => x.face === face);
    if (!h) { values.handles[face] = { on: false, type: "lever", ...HANDLE_DEFAULTS.lever, touched: false }; continue; }
    const dims = { ...HANDLE_DEFAULTS[h.type] };
    for (const k of ["length", "radius", "standoff"]) if (h[k] != null) dims[k] = h[k];
    const placement = handlePlacementFromX_DH(h.X_DH, { width: spec.width, handle_type: h.type, length: dims.length });
    values.handles[face] = { on: true, type: h.type, ...dims, height: round(placement.height, 4),
      latch_offset: round(placement.latch_offset, 4), touched: false };
  }
  return values;
}
