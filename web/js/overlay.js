// Drawing a detection over its frame, shared by the Detections tab and the Live tab.

/** Grasp points as crosses: marks = [[p_W or null, css colour], ...], project = p_W -> [u, v] | null
 * (geometry.projector), width = the image's width in pixels (sizes the crosses to it). */
export function drawGraspMarks(ctx, marks, project, width) {
  const s = Math.max(8, width / 45);
  ctx.lineWidth = Math.max(2, width / 320);
  for (const [p, color] of marks) {
    const q = p && project(p);
    if (!q) continue;
    ctx.strokeStyle = color;
    ctx.beginPath();
    ctx.moveTo(q[0] - s, q[1]); ctx.lineTo(q[0] + s, q[1]);
    ctx.moveTo(q[0], q[1] - s); ctx.lineTo(q[0], q[1] + s);
    ctx.stroke();
  }
}

/** An image element once loaded from ``url`` (null when it fails to load). */
export function loadImage(url) {
  return new Promise((resolve) => {
    const img = new Image();
    img.onload = () => resolve(img);
    img.onerror = () => resolve(null);
    img.src = url;
  });
}
