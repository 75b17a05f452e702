// What happened, in words and one colour, the same on every tab: a trial, a plan, a detection or a
// refused request is one of
//   passed   (green)  passed through the door / opened (no pass asked) / plan built / handle found
//   stopped  (amber)  opened, but then stopped (letting go, retreating, passing through), and why
//   failed   (red)    not opened / not found
//   locked   (violet) the robot tried the handle and reported the door locked (right or wrong: said)
//   refused  (grey)   nothing was tried: the API or the planner said no, and why
//   pending  (blue)   queued or running
// A trial's kind follows its result's outcome (pipeline/execution/passage.py OUTCOMES: passed, opened,
// opened_stopped, not_opened, locked); a trial stored before outcomes existed keeps today's wording,
// and any stop after its opening is amber there too.
// outcome*() return {kind, label, text}; showOutcome() writes one into an element with the matching
// CSS class (css/console.css: .outcome-<kind>, .badge-<kind>).

import { fmt } from "./state.js";

export const OUTCOME_KINDS = ["passed", "stopped", "failed", "locked", "refused", "pending"];

function outcome(kind, label, text) { return { kind, label, text }; }

function times(n) { return n === 1 ? "once" : n === 2 ? "twice" : `${n} times`; }

/** A finished trial whose result has an outcome (TrialResult.outcome). */
function verdictOutcome(t, r, how, force) {
  const opened = `Opened in ${fmt(t.time_to_open_s, 1)} s`;
  switch (r.outcome) {
    case "passed":
      return outcome("passed", "Passed through", `Passed through the door · ${opened.toLowerCase()} · ${force} (${how})`);
    case "opened":
      return outcome("passed", "Opened", `${opened} · ${force} (${how})`);
    case "opened_stopped": {
      const why = r.after_open || t.cause || "the robot did not get through the doorway";
      return outcome("stopped", "Opened, then stopped", `${opened}, but stopped: ${why} · ${force} (${how})`);
    }
    case "locked": {
      const tries = times((r.retries || []).length + 1);
      const wrong = r.locked === false ? " — the door was not locked" : "";
      return outcome("locked", "Locked",
        `Locked: the robot tried the handle ${tries} and reported the door locked${wrong} · ${force} (${how})`);
    }
    default: {
      const where = r.stopped_phase ? ` (stopped in ${r.stopped_phase})` : "";
      return outcome("failed", "Not opened", `Not opened: ${t.cause}${where} · ${force} (${how})`);
    }
  }
}

/** A simulated trial (TrialPublic). */
export function trialOutcome(t) {
  const how = `${t.mode}, seed ${t.seed}`;
  if (t.status === "queued") return outcome("pending", "Queued", `trial #${t.id} queued (${how})`);
  if (t.status === "running")
    return outcome("pending", "Running", `trial #${t.id} running in simulation: ${Math.round(100 * t.progress)} % (${how}) — watch the 3D view`);
  if (t.status === "cancelled") return outcome("refused", "Cancelled", `trial #${t.id} cancelled`);
  if (t.status === "error") return outcome("refused", "Could not run", `trial #${t.id} could not run: ${t.message}`);
  const r = t.result || {};
  const force = `peak hand force ${fmt(t.peak_force_n, 0)} N`;
  if (r.outcome) return verdictOutcome(t, r, how, force);
  // a trial stored before outcomes existed: today's wording
  const stoppedAfter = r.after_open || (t.success && t.cause);
  if (t.success && stoppedAfter) // the door opened; letting go or the retreat then stopped: not a clean pass
    return outcome("stopped", "Opened, then stopped",
      `Opened in ${fmt(t.time_to_open_s, 1)} s, then stopped while letting go: ${stoppedAfter} · ${force} (${how})`);
  if (t.success) return outcome("passed", "Opened", `Opened in ${fmt(t.time_to_open_s, 1)} s · ${force} (${how})`);
  if (r.after_open && r.after_open === t.cause) // the swing ended short, then the retreat stopped: say both
    return outcome("failed", "Not opened",
      `Not opened: the leaf reached ${fmt(r.max_leaf_angle_deg, 1)}° of ${fmt(r.success_angle_deg, 1)}° · ${force} · letting go: ${r.after_open} (${how})`);
  const where = r.stopped_phase ? ` (stopped in ${r.stopped_phase})` : "";
  return outcome("failed", "Not opened", `Not opened: ${t.cause}${where} · ${force} (${how})`);
}

/** A plan (PlanPublic): built, or refused by the planner (its reason). */
export function planOutcome(p) {
  if (p.status === "ok") return outcome("passed", "Plan built", `Plan #${p.id}: ${p.n_waypoints ?? (p.result?.waypoints || []).length} waypoints, ${fmt(p.duration_s, 1)} s`);
  return outcome("refused", "Refused", `Plan #${p.id} refused: ${p.reason}`);
}

/** A detection (DetectionPublic): the handle found, or why not. */
export function detectionOutcome(d) {
  if (d.found) return outcome("passed", "Found", `Detection #${d.id}: handle found`);
  return outcome("failed", "Not found", `Detection #${d.id}: not found — ${d.reason || d.estimate?.reason || ""}`);
}

/** A request the API refused (4xx) or could not answer. what: "No plan", "Not uploaded", ... */
export function refusedOutcome(what, status, reason) {
  return outcome("refused", "Refused", `${what}${status ? ` (${status})` : ""}: ${reason}`);
}

/** A small coloured word for list rows. */
export function badge(o) {
  const span = document.createElement("span");
  span.className = `badge badge-${o.kind}`;
  span.dataset.outcome = o.kind;
  span.textContent = o.label;
  return span;
}

/** Write an outcome into a result box: class `result outcome-<kind>` (plus the older `ok` / `refused`
 * for passed / refused), data-outcome, a badge and the text (in .outcome). extraHtml: trusted HTML after. */
export function showOutcome(el, o, extraHtml = "") {
  el.className = `result outcome-${o.kind}${o.kind === "passed" ? " ok" : o.kind === "refused" ? " refused" : ""}`;
  el.dataset.outcome = o.kind;
  el.replaceChildren(badge(o), document.createTextNode(" "));
  const text = document.createElement("span");
  text.className = "outcome";
  text.textContent = o.text;
  el.appendChild(text);
  if (extraHtml) el.insertAdjacentHTML("beforeend", extraHtml);
}

/** The same for a one-line message (.msg). */
export function showOutcomeMsg(el, o) {
  el.className = `msg outcome-text-${o.kind}`;
  el.dataset.outcome = o.kind;
  el.replaceChildren(badge(o), document.createTextNode(` ${o.text}`));
}
