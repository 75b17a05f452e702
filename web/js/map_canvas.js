// The occupancy map on a <canvas>: pan (drag), zoom (wheel, around the cursor), clicks reported in
// the map frame W, overlays drawn in W. Also finds the nearest wall (occupied cell or wall polyline)
// for snapping door clicks.

import { imageToWorld, worldToImage } from "./geometry.js";

export class MapCanvas {
  constructor(canvas) {
    this.canvas = canvas;
    this.ctx = canvas.getContext("2d");
    this.map = null;
    this.image = null;
    this.occupiedUV = null; // Float32Array [u0, v0, u1, v1, ...] of occupied cell centres (image px)
    this.scale = 1;
    this.tx = 0;
    this.ty = 0;
    this.overlays = [];
    this.onClick = null;
    this.onHover = null;
    this._drag = null;
    canvas.addEventListener("wheel", (e) => this._wheel(e), { passive: false });
    canvas.addEventListener("mousedown", (e) => this._down(e));
    window.addEventListener("mousemove", (e) => this._move(e));
    window.addEventListener("mouseup", (e) => this._up(e));
    new ResizeObserver(() => this.resize()).observe(canvas);
  }

  resize() {
    const r = this.canvas.getBoundingClientRect();
    const w = Math.max(1, Math.round(r.width));
    const h = Math.max(1, Math.round(r.height));
    if (this.canvas.width !== w || this.canvas.height !== h) {
      this.canvas.width = w;
      this.canvas.height = h;
      if (this.image && !this._userMoved) this.fit();
      this.draw();
    }
  }

  /** map: MapPublic (resolution_m, origin_xyyaw, width_px, height_px, occupied_thresh, negate, walls). */
  async setMap(map, imageUrl) {
    this.map = map;
    this.image = null;
    this.occupiedUV = null;
    this._userMoved = false;
    if (!map) { this.draw(); return; }
    const img = new Image();
    img.decoding = "sync";
    await new Promise((resolve, reject) => {
      img.onload = resolve;
      img.onerror = () => reject(new Error(`map image ${imageUrl} could not be loaded`));
      img.src = imageUrl;
    });
    this.image = img;
    this._findOccupied();
    this.fit();
    this.draw();
  }

  _findOccupied() {
    const { width, height } = this.image;
    const off = document.createElement("canvas");
    off.width = width;
    off.height = height;
    const octx = off.getContext("2d", { willReadFrequently: true });
    octx.drawImage(this.image, 0, 0);
    const data = octx.getImageData(0, 0, width, height).data;
    const thresh = this.map.occupied_thresh ?? 0.65;
    const negate = !!this.map.negate;
    const uv = [];
    for (let i = 0, n = width * height; i < n; i++) {
      const v = (data[4 * i] + data[4 * i + 1] + data[4 * i + 2]) / 3;
      const p = negate ? v / 255 : (255 - v) / 255;
      if (p > thresh && data[4 * i + 3] > 0) uv.push((i % width) + 0.5, Math.floor(i / width) + 0.5);
    }
    this.occupiedUV = Float32Array.from(uv);
  }

  fit() {
    if (!this.image) return;
    const { width, height } = this.canvas;
    const s = 0.95 * Math.min(width / this.image.width, height / this.image.height);
    this.scale = s;
    this.tx = (width - s * this.image.width) / 2;
    this.ty = (height - s * this.image.height) / 2;
  }

  // image pixel <-> screen
  imageToScreen(uv) { return [uv[0] * this.scale + this.tx, uv[1] * this.scale + this.ty]; }
  screenToImage(xy) { return [(xy[0] - this.tx) / this.scale, (xy[1] - this.ty) / this.scale]; }
  worldToScreen(p_W) { return this.imageToScreen(worldToImage(this.map, p_W)); }
  screenToWorld(xy) { return imageToWorld(this.map, this.screenToImage(xy)); }
  /** Screen pixels per metre. */
  get pxPerMetre() { return this.map ? this.scale / this.map.resolution_m : 1; }

  /** Nearest point on a wall to p_W within maxDist [m]: occupied cell centre or wall polyline. */
  nearestWall(p_W, maxDist) {
    if (!this.map) return null;
    // a named wall polyline is the wall's centre line: exact, so it wins when one is in reach
    let best = null;
    let bestD = maxDist;
    for (const wall of this.map.walls || []) {
      const pts = wall.points;
      for (let i = 0; i + 1 < pts.length; i++) {
        const q = closestOnSegment(p_W, pts[i], pts[i + 1]);
        const d = Math.hypot(q[0] - p_W[0], q[1] - p_W[1]);
        if (d < bestD) { bestD = d; best = q; }
      }
    }
    if (best) return { point: best, distance: bestD, kind: "wall line" };
    if (this.occupiedUV) {
      const [u, v] = worldToImage(this.map, p_W);
      const r = maxDist / this.map.resolution_m;
      const a = this.occupiedUV;
      let bi = -1;
      let bd2 = r * r;
      for (let i = 0; i < a.length; i += 2) {
        const du = a[i] - u;
        const dv = a[i + 1] - v;
        const d2 = du * du + dv * dv;
        if (d2 < bd2) { bd2 = d2; bi = i; }
      }
      if (bi >= 0) {
        best = imageToWorld(this.map, [a[bi], a[bi + 1]]);
        bestD = Math.sqrt(bd2) * this.map.resolution_m;
      }
    }
    return best ? { point: best, distance: bestD, kind: "occupied cell" } : null;
  }

  draw() {
    const { ctx, canvas } = this;
    ctx.setTransform(1, 0, 0, 1, 0, 0);
    ctx.fillStyle = "#d8dbe0";
    ctx.fillRect(0, 0, canvas.width, canvas.height);
    if (!this.map || !this.image) {
      ctx.fillStyle = "#555";
      ctx.font = "14px sans-serif";
      ctx.fillText("No map: import a ROS map (YAML + PGM/PNG) on the right.", 16, 28);
      return;
    }
    ctx.imageSmoothingEnabled = false;
    ctx.setTransform(this.scale, 0, 0, this.scale, this.tx, this.ty);
    ctx.drawImage(this.image, 0, 0);
    ctx.setTransform(1, 0, 0, 1, 0, 0);
    ctx.strokeStyle = "#2b5fab";
    ctx.lineWidth = 2;
    for (const wall of this.map.walls || []) {
      ctx.beginPath();
      wall.points.forEach((p, i) => {
        const [x, y] = this.worldToScreen(p);
        if (i === 0) ctx.moveTo(x, y); else ctx.lineTo(x, y);
      });
      ctx.stroke();
    }
    for (const overlay of this.overlays) overlay(ctx, this);
  }

  _pos(e) {
    const r = this.canvas.getBoundingClientRect();
    return [e.clientX - r.left, e.clientY - r.top];
  }

  _wheel(e) {
    if (!this.image) return;
    e.preventDefault();
    const [x, y] = this._pos(e);
    const f = Math.exp(-e.deltaY * 0.0015);
    const s = Math.min(80, Math.max(0.05, this.scale * f));
    const k = s / this.scale;
    this.tx = x - k * (x - this.tx);
    this.ty = y - k * (y - this.ty);
    this.scale = s;
    this._userMoved = true;
    this.draw();
  }

  zoomBy(f) {
    const x = this.canvas.width / 2;
    const y = this.canvas.height / 2;
    this.tx = x - f * (x - this.tx);
    this.ty = y - f * (y - this.ty);
    this.scale *= f;
    this._userMoved = true;
    this.draw();
  }

  _down(e) {
    if (!this.image) return;
    this._drag = { start: this._pos(e), tx: this.tx, ty: this.ty, moved: false };
  }

  _move(e) {
    const pos = this._pos(e);
    if (this._drag) {
      const dx = pos[0] - this._drag.start[0];
      const dy = pos[1] - this._drag.start[1];
      if (Math.hypot(dx, dy) > 4) this._drag.moved = true;
      if (this._drag.moved) {
        this.tx = this._drag.tx + dx;
        this.ty = this._drag.ty + dy;
        this._userMoved = true;
        this.draw();
      }
    } else if (this.map && this.onHover && e.target === this.canvas) {
      this.onHover(this.screenToWorld(pos));
    }
  }

  _up(e) {
    if (!this._drag) return;
    const drag = this._drag;
    this._drag = null;
    if (!drag.moved && this.onClick && this.map) this.onClick(this.screenToWorld(this._pos(e)));
  }
}

export function closestOnSegment(p, a, b) {
  const dx = b[0] - a[0];
  const dy = b[1] - a[1];
  const L2 = dx * dx + dy * dy;
  const t = L2 > 0 ? Math.min(1, Math.max(0, ((p[0] - a[0]) * dx + (p[1] - a[1]) * dy) / L2)) : 0;
  return [a[0] + t * dx, a[1] + t * dy];
}

/** Draw a door (plan view) on a MapCanvas: leaf, hinge dot, swing arc, handle marks. */
export function drawDoor(ctx, view, spec, { selected = false, color = "#b06a1f", openingRad = 0 } = {}) {
  const X = spec.X_WD;
  const toW = (x, y) => [X[0][0] * x + X[0][1] * y + X[0][3], X[1][0] * x + X[1][1] * y + X[1][3]];
  // the leaf turned about the hinge by the opening (ccw: +, cw: -)
  const a = (spec.swing === "ccw" ? 1 : -1) * openingRad;
  const leafW = (x, y) => toW(Math.cos(a) * x - Math.sin(a) * y, Math.sin(a) * x + Math.cos(a) * y);
  const w = spec.width;
  const t = spec.thickness;
  const corners = [[0, -t / 2], [w, -t / 2], [w, t / 2], [0, t / 2]].map(([x, y]) => view.worldToScreen(leafW(x, y)));
  ctx.save();
  ctx.fillStyle = selected ? "#ff9d2e" : color;
  ctx.strokeStyle = selected ? "#c21" : "#5a3000";
  ctx.lineWidth = selected ? 3 : 1.5;
  ctx.beginPath();
  corners.forEach(([x, y], i) => (i ? ctx.lineTo(x, y) : ctx.moveTo(x, y)));
  ctx.closePath();
  ctx.fill();
  ctx.stroke();
  const sign = spec.swing === "ccw" ? 1 : -1;
  ctx.setLineDash([5, 4]);
  ctx.beginPath();
  for (let i = 0; i <= 24; i++) {
    const th = (sign * (Math.PI / 2) * i) / 24;
    const [x, y] = view.worldToScreen(toW(w * Math.cos(th), w * Math.sin(th)));
    if (i === 0) ctx.moveTo(x, y); else ctx.lineTo(x, y);
  }
  ctx.stroke();
  ctx.setLineDash([]);
  const [hx, hy] = view.worldToScreen(toW(0, 0));
  ctx.fillStyle = "#111";
  ctx.beginPath();
  ctx.arc(hx, hy, 4, 0, 2 * Math.PI);
  ctx.fill();
  for (const h of spec.handles || []) {
    const p = h.X_DH;
    const [x, y] = view.worldToScreen(leafW(p[0][3], p[1][3]));
    ctx.fillStyle = h.face === "+y" ? "#1e6fd9" : "#8a2be2";
    ctx.beginPath();
    ctx.arc(x, y, 3.5, 0, 2 * Math.PI);
    ctx.fill();
  }
  if (spec.name) {
    const [lx, ly] = view.worldToScreen(toW(w / 2, 0));
    ctx.fillStyle = "#222";
    ctx.font = "12px sans-serif";
    ctx.fillText(spec.name, lx + 6, ly - 6);
  }
  ctx.restore();
}
