// Pure geometry for the console (no DOM): 4x4 transforms as row-major nested arrays, the door
// spec's canonical handle frame (a port of pipeline.io.door_spec.make_X_DH), door pose from two
// clicks, ROS map <-> grid transforms (a port of pipeline.io.ros_map.OccupancyMap), and the
// door-spec checks of pipeline.io.door_spec.parse_door_spec. tests/web/ checks each against Python.

export const HANDLE_TYPES = ["lever", "knob", "pull_bar", "push_bar", "flush"];
export const FACES = ["+y", "-y"];
export const SWINGS = ["cw", "ccw"];
export const DOOR_BOUNDS = { width: [0.3, 3.0], height: [1.0, 4.0], thickness: [0.01, 0.2] };
export const DIM_BOUNDS = { length: [0.02, 2.0], radius: [0.003, 0.08], standoff: [0.01, 0.2] };
export const REQUIRED_DIMS = {
  lever: ["length", "radius", "standoff"],
  knob: ["radius", "standoff"],
  pull_bar: ["length", "radius", "standoff"],
  push_bar: ["length", "radius", "standoff"],
  flush: ["length", "radius"],  // the opening's long side and half its short side; no standoff
};

export function identity4() {
  return [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]];
}

export function matmul4(A, B) {
  const C = [[0, 0, 0, 0], [0, 0, 0, 0], [0, 0, 0, 0], [0, 0, 0, 0]];
  for (let i = 0; i < 4; i++)
    for (let j = 0; j < 4; j++) {
      let s = 0;
      for (let k = 0; k < 4; k++) s += A[i][k] * B[k][j];
      C[i][j] = s;
    }
  return C;
}

export function invert4(X) {
  // closed-form inverse of a rigid transform: [R^T, -R^T p]
  const R = [0, 1, 2].map((i) => [0, 1, 2].map((j) => X[j][i]));
  const p = [X[0][3], X[1][3], X[2][3]];
  const out = identity4();
  for (let i = 0; i < 3; i++) {
    for (let j = 0; j < 3; j++) out[i][j] = R[i][j];
    out[i][3] = -(R[i][0] * p[0] + R[i][1] * p[1] + R[i][2] * p[2]);
  }
  return out;
}

/** A pinhole projection of points in W into the image of a camera at X_WC with intrinsics K (3x3):
 * p_W -> [u, v] in pixels, or null for a point on or behind the camera plane. */
export function projector(X_WC, K) {
  const X_CW = invert4(X_WC);
  return (p) => {
    const q = [0, 1, 2].map((k) => X_CW[k][0] * p[0] + X_CW[k][1] * p[1] + X_CW[k][2] * p[2] + X_CW[k][3]);
    return q[2] > 1e-6 ? [K[0][0] * q[0] / q[2] + K[0][2], K[1][1] * q[1] / q[2] + K[1][2]] : null;
  };
}

export function cross(a, b) {
  return [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]];
}

export function translation(X) {
  return [X[0][3], X[1][3], X[2][3]];
}

export function makeTransform(columns, p) {
  // columns: [x_axis, y_axis, z_axis] (each a 3-vector), p: origin
  const X = identity4();
  for (let i = 0; i < 3; i++) {
    for (let j = 0; j < 3; j++) X[i][j] = columns[j][i];
    X[i][3] = p[i];
  }
  return X;
}

/** Rotation angle [rad] between the rotation blocks of X and Y (geodesic, in [0, pi]). */
export function rotationAngle(X, Y) {
  let trace = 0;
  for (let i = 0; i < 3; i++) for (let k = 0; k < 3; k++) trace += X[k][i] * Y[k][i];
  return Math.acos(Math.min(1, Math.max(-1, (trace - 1) / 2)));
}

export function distance3(a, b) {
  return Math.hypot(a[0] - b[0], a[1] - b[1], a[2] - b[2]);
}

/** Port of pipeline.io.door_spec.make_X_DH: canonical grasp frame X_DH (4x4). */
export function makeX_DH({ width, thickness, face, handle_type, height, latch_offset, standoff, length = 0.0 }) {
  if (!FACES.includes(face)) throw new Error(`face: must be one of ${pyTuple(FACES)}, got ${pyRepr(face)}`);
  if (!HANDLE_TYPES.includes(handle_type))
    throw new Error(`type: must be one of ${pyTuple(HANDLE_TYPES)}, got ${pyRepr(handle_type)}`);
  const sign = face === "+y" ? 1.0 : -1.0;
  const z_H = [0.0, sign, 0.0];
  const y_surface = sign * (thickness / 2.0 + standoff);
  const x_spindle = width - latch_offset;
  let x_H, p;
  if (handle_type === "lever") {
    x_H = [-1.0, 0.0, 0.0];
    p = [x_spindle - length / 2.0, y_surface, height];
  } else if (handle_type === "knob") {
    x_H = [1.0, 0.0, 0.0];
    p = [x_spindle, y_surface, height];
  } else if (handle_type === "pull_bar") {
    x_H = [0.0, 0.0, 1.0];
    p = [x_spindle, y_surface, height];
  } else if (handle_type === "flush") {
    x_H = [0.0, 0.0, 1.0];
    p = [x_spindle, (sign * thickness) / 2.0, height];
  } else {
    x_H = [1.0, 0.0, 0.0];
    p = [x_spindle - length / 2.0, y_surface, height];
  }
  const y_H = cross(z_H, x_H);
  return makeTransform([x_H, y_H, z_H], p);
}

/** Inverse of makeX_DH's placement: {height, latch_offset} from a stored X_DH (for editing). */
export function handlePlacementFromX_DH(X_DH, { width, handle_type, length = 0.0 }) {
  const p = translation(X_DH);
  const halfLength = handle_type === "lever" || handle_type === "push_bar" ? length / 2.0 : 0.0;
  return { height: p[2], latch_offset: width - (p[0] + halfLength) };
}

/** X_WD from a hinge point and a latch point on the floor (W, metres): origin at the hinge, +x
 * toward the latch, +z up; width = their distance. */
export function doorPoseFromClicks(hinge_W, latch_W) {
  const dx = latch_W[0] - hinge_W[0];
  const dy = latch_W[1] - hinge_W[1];
  const width = Math.hypot(dx, dy);
  if (!(width > 1e-9)) throw new Error("latch point: must differ from the hinge point");
  const c = dx / width;
  const s = dy / width;
  const X_WD = [[c, -s, 0, hinge_W[0]], [s, c, 0, hinge_W[1]], [0, 0, 1, 0], [0, 0, 0, 1]];
  return { X_WD, width };
}

// ------------------------------------------------------------------ ROS map transforms
/** map: {resolution_m, origin_xyyaw: [x, y, yaw], width_px, height_px}. Row 0 = top of the image. */
export function worldToGrid(map, p_W) {
  const [x0, y0, yaw] = map.origin_xyyaw;
  const c = Math.cos(yaw);
  const s = Math.sin(yaw);
  const dx = p_W[0] - x0;
  const dy = p_W[1] - y0;
  const gx = c * dx + s * dy; // R_WG^T (p - origin)
  const gy = -s * dx + c * dy;
  const col = Math.floor(gx / map.resolution_m);
  const rowFromBottom = Math.floor(gy / map.resolution_m);
  return [map.height_px - 1 - rowFromBottom, col];
}

/** Cell (row, col) -> its centre in W. */
export function gridToWorld(map, rc) {
  const [x0, y0, yaw] = map.origin_xyyaw;
  const gx = (rc[1] + 0.5) * map.resolution_m;
  const gy = (map.height_px - 1 - rc[0] + 0.5) * map.resolution_m;
  const c = Math.cos(yaw);
  const s = Math.sin(yaw);
  return [x0 + c * gx - s * gy, y0 + s * gx + c * gy];
}

/** Continuous image pixel (u right, v down, (0, 0) = top-left corner of the image) -> W. */
export function imageToWorld(map, uv) {
  const [x0, y0, yaw] = map.origin_xyyaw;
  const gx = uv[0] * map.resolution_m;
  const gy = (map.height_px - uv[1]) * map.resolution_m;
  const c = Math.cos(yaw);
  const s = Math.sin(yaw);
  return [x0 + c * gx - s * gy, y0 + s * gx + c * gy];
}

/** W -> continuous image pixel (inverse of imageToWorld). */
export function worldToImage(map, p_W) {
  const [x0, y0, yaw] = map.origin_xyyaw;
  const c = Math.cos(yaw);
  const s = Math.sin(yaw);
  const dx = p_W[0] - x0;
  const dy = p_W[1] - y0;
  const gx = c * dx + s * dy;
  const gy = -s * dx + c * dy;
  return [gx / map.resolution_m, map.height_px - gy / map.resolution_m];
}

// ------------------------------------------------------------------ door-spec checks
/** A number as Python's repr(float) writes it (1 -> "1.0"), so messages match the API's word for word. */
export function pyFloat(v) {
  if (!Number.isFinite(v)) return String(v);
  return Number.isInteger(v) ? v.toFixed(1) : String(v);
}

/** repr() of a JSON value as Python writes it in the API's messages ('x', None, True, 1.5). */
export function pyRepr(v) {
  if (v === null || v === undefined) return "None";
  if (typeof v === "boolean") return v ? "True" : "False";
  if (typeof v === "number") return pyFloat(v);
  if (typeof v === "string") return v.includes("'") && !v.includes('"') ? `"${v}"` : `'${v.replace(/'/g, "\\'")}'`;
  if (Array.isArray(v)) return `[${v.map(pyRepr).join(", ")}]`;
  return `{${Object.entries(v).map(([k, x]) => `${pyRepr(k)}: ${pyRepr(x)}`).join(", ")}}`;
}

/** A Python tuple's repr: ('cw', 'ccw'). */
export function pyTuple(items) {
  return `(${items.map(pyRepr).join(", ")})`;
}

function checkNumber(d, key, where, bounds) {
  if (!(key in d) || d[key] === null || d[key] === undefined || d[key] === "") return `${where}${key}: missing`;
  const v = d[key];
  if (typeof v !== "number" || Number.isNaN(v)) return `${where}${key}: expected a number in metres, got ${pyRepr(v)}`;
  if (!Number.isFinite(v)) return `${where}${key}: must be finite`;
  if (bounds && !(bounds[0] <= v && v <= bounds[1]))
    return `${where}${key}: ${pyFloat(v)} m outside the plausible range [${pyFloat(bounds[0])}, ${pyFloat(bounds[1])}] m`;
  return null;
}

function checkTransform(X, name) {
  if (!Array.isArray(X) || X.length !== 4 || X.some((r) => !Array.isArray(r) || r.length !== 4))
    return `${name}: expected shape (4, 4)`;
  if (X.flat().some((v) => typeof v !== "number" || !Number.isFinite(v))) return `${name}: contains NaN or inf`;
  const tol = 1e-4;
  if ([0, 0, 0, 1].some((v, j) => Math.abs(X[3][j] - v) > tol)) return `${name}: last row must be [0, 0, 0, 1]`;
  for (let i = 0; i < 3; i++)
    for (let j = 0; j < 3; j++) {
      let dot = 0;
      for (let k = 0; k < 3; k++) dot += X[k][i] * X[k][j];
      if (Math.abs(dot - (i === j ? 1 : 0)) > tol) return `${name}: rotation block is not orthonormal with det +1`;
    }
  const R = X;
  const det = R[0][0] * (R[1][1] * R[2][2] - R[1][2] * R[2][1]) - R[0][1] * (R[1][0] * R[2][2] - R[1][2] * R[2][0])
    + R[0][2] * (R[1][0] * R[2][1] - R[1][1] * R[2][0]);
  if (det < 0) return `${name}: rotation block is not orthonormal with det +1`;
  return null;
}

/** The checks of parse_door_spec, in its order; returns the list of messages (empty = valid).
 * The first message is the one the API's 422 would name. */
export function validateDoorSpec(spec) {
  const errors = [];
  if (typeof spec !== "object" || spec === null) return ["door spec: expected a JSON object"];
  if (typeof spec.name !== "string" || !spec.name.trim()) errors.push("name: expected a non-empty string");
  for (const key of ["width", "height", "thickness"]) {
    const e = checkNumber(spec, key, "", DOOR_BOUNDS[key]);
    if (e) errors.push(e);
  }
  if (!SWINGS.includes(spec.swing)) errors.push(`swing: must be one of ${pyTuple(SWINGS)}, got ${pyRepr(spec.swing)}`);
  if (!("X_WD" in spec)) errors.push("X_WD: missing");
  else {
    const e = checkTransform(spec.X_WD, "X_WD");
    if (e) errors.push(e);
  }
  const handles = spec.handles ?? [];
  if (!Array.isArray(handles)) return errors.concat(["handles: expected a list"]);
  const seen = new Set();
  handles.forEach((h, i) => {
    const where = `handles[${i}].`;
    if (!FACES.includes(h.face)) { errors.push(`${where}face: must be one of ${pyTuple(FACES)}, got ${pyRepr(h.face)}`); return; }
    if (seen.has(h.face)) errors.push(`${where}face: a handle on face ${h.face} is already given`);
    seen.add(h.face);
    if (!HANDLE_TYPES.includes(h.type)) { errors.push(`${where}type: must be one of ${pyTuple(HANDLE_TYPES)}, got ${pyRepr(h.type)}`); return; }
    if (!h.X_DH) { errors.push(`${where}X_DH: missing`); return; }
    const e = checkTransform(h.X_DH, `${where}X_DH`);
    if (e) { errors.push(e); return; }
    for (const k of REQUIRED_DIMS[h.type]) {
      const de = checkNumber(h, k, where, DIM_BOUNDS[k]);
      if (de) errors.push(de);
    }
    if (h.type === "flush" && ![undefined, null, 0].includes(h.standoff))
      errors.push(`${where}standoff: a flush handle lies in the leaf plane (its grasp point is on the face); give no standoff, got ${pyRepr(h.standoff)}`);
    const p = translation(h.X_DH);
    const width = Number(spec.width);
    const height = Number(spec.height);
    const thickness = Number(spec.thickness);
    if (!(-0.05 <= p[0] && p[0] <= width + 0.05 && 0.0 <= p[2] && p[2] <= height))
      errors.push(`${where}X_DH: grasp point [${p.map((v) => pyFloat(Math.round(v * 1000) / 1000)).join(", ")}] lies outside the door leaf`);
    const sign = h.face === "+y" ? 1 : -1;
    if (h.type === "flush") {
      if (Math.sign(p[1]) !== sign || Math.abs(Math.abs(p[1]) - thickness / 2.0) > 0.002)
        errors.push(`${where}X_DH: a flush handle's grasp point lies on face ${h.face} (y = ${sign > 0 ? "+" : "-"}${(thickness / 2).toFixed(3)} m), got y=${p[1].toFixed(3)} m`);
    } else if (Math.sign(p[1]) !== sign || Math.abs(p[1]) < thickness / 2.0)
      errors.push(`${where}X_DH: grasp point y=${p[1].toFixed(3)} m is not in front of face ${h.face}`);
    if (h.X_DH[1][2] * sign < Math.cos((20 * Math.PI) / 180))
      errors.push(`${where}X_DH: +z must be the outward normal of face ${h.face}`);
  });
  return errors;
}

/** Estimate vs prior: distance [mm], angle [deg] between X_WH's, sigma [mm]. */
export function compareEstimate(estimate, prior_X_WH) {
  if (!estimate || !estimate.found || !estimate.X_WH || !prior_X_WH) return null;
  return {
    distance_mm: 1000 * distance3(translation(estimate.X_WH), translation(prior_X_WH)),
    angle_deg: (rotationAngle(estimate.X_WH, prior_X_WH) * 180) / Math.PI,
    sigma_mm: estimate.sigma_p_m == null ? null : 1000 * estimate.sigma_p_m,
  };
}
