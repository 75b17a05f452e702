// Plan tab, "Simulation" box: Execute in simulation runs the shown plan in physics (POST
// /api/plans/{id}/trials); while it runs, the 3D view shows it live and this box its progress; then the
// outcome (opened: time and peak hand force; or why not). Earlier trials of the plan are listed with
// Replay in 3D (POST /api/trials/{id}/replay), which also shows under the list what the robot saw at each
// look (js/trial_frames.js), and an MCAP link.

import { api } from "./api.js";
import { badge, refusedOutcome, showOutcome, trialOutcome } from "./outcome.js";
import { recordingLink } from "./state.js";
import { showTrialFrames } from "./trial_frames.js";

const $ = (id) => document.getElementById(id);
let planId = null;
let polling = null; // trial id being followed

export function initTrials() {
  $("trial-form").addEventListener("submit", (e) => { e.preventDefault(); runTrial(); });
  $("trial-cancel").addEventListener("click", async () => {
    if (polling == null) return;
    const r = await api.cancelTrial(polling);
    if (!r.ok) showError("Not cancelled", r);
  });
}

/** Show the box for this plan (PlanPublic), or hide it (null, or a refused plan). */
export function showTrialsFor(plan) {
  const box = $("trial-box");
  const runnable = plan && plan.status === "ok";
  box.hidden = !runnable;
  if (!runnable) { planId = null; return; }
  if (planId !== plan.id) {
    planId = plan.id;
    $("trial-result").textContent = "";
    $("trial-result").className = "result";
    $("trial-frames").hidden = true;
    $("trial-frames").replaceChildren();
  }
  loadTrials();
}

async function runTrial() {
  if (planId == null) return;
  const el = $("trial-form").elements;
  const body = { mode: el.mode.value, seed: Number(el.seed.value || 0) };
  $("run-trial").disabled = true;
  const r = await api.runTrial(planId, body);
  if (!r.ok) {
    $("run-trial").disabled = false;
    showError("No trial", r);
    return;
  }
  follow(r.body);
}

function showError(what, r) {
  showOutcome($("trial-result"), refusedOutcome(what, r.status, r.reason));
}

async function follow(trial) {
  polling = trial.id;
  $("trial-cancel").hidden = false;
  let t = trial;
  while (polling === trial.id && ["queued", "running"].includes(t.status)) {
    renderTrial(t);
    await new Promise((resolve) => setTimeout(resolve, 500));
    const r = await api.trial(trial.id);
    if (r.ok) t = r.body;
  }
  if (polling !== trial.id) return; // another one took over
  polling = null;
  $("trial-cancel").hidden = true;
  $("run-trial").disabled = false;
  renderTrial(t);
  loadTrials();
}

/** One line for a trial: its outcome, or where it is (js/outcome.js trialOutcome). */
export function outcomeText(t) { return trialOutcome(t).text; }

function renderTrial(t) {
  const res = $("trial-result");
  showOutcome(res, trialOutcome(t));
  res.dataset.trialId = t.id;
  res.dataset.status = t.status;
}

async function loadTrials() {
  const ul = $("trial-list");
  ul.replaceChildren();
  if (planId == null) return;
  const r = await api.trials(planId);
  if (!r.ok) return;
  for (const t of r.body.slice().reverse()) {
    const li = document.createElement("li");
    li.dataset.trialId = t.id;
    const o = trialOutcome(t);
    const text = Object.assign(document.createElement("span"), { textContent: o.text });
    li.dataset.outcome = o.kind;
    li.replaceChildren(badge(o), text);
    if (t.has_record) {
      const replay = document.createElement("button");
      replay.type = "button";
      replay.className = "small replay";
      replay.textContent = "Replay in 3D";
      replay.title = "play the recorded trial back in the 3D view (its own slider, Play, Pause) and show what the robot saw";
      replay.addEventListener("click", async (e) => {
        e.stopPropagation();
        const rr = await api.replayTrial(t.id);
        if (!rr.ok) { showError("Not replayed", rr); return; }
        await showTrialFrames($("trial-frames"), t.id);
      });
      li.appendChild(replay);
      li.appendChild(recordingLink("trials", t.id));
    }
    ul.appendChild(li);
  }
}
