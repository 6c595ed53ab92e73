// The guided flow at the top of the page: the steps session → capture →
// touches → calibrate → check → use as a stepper, each done, next, running,
// ready or not yet possible (and then why), derived only from the open
// session's view, the daemon's status and the job this page runs; and the
// sticky status line under it: what runs now, else what to do next.

import { $, CONSOLE_ID, esc, fmt, latestCalibration, on, onDisabled, onView, state } from "./api.js";

/// The fewest touches a fit takes (the engine's MIN_LANDMARKS).
const MIN_TOUCHES = 4;

const STEPS = [
  ["sessions", "Session"], ["capture", "Capture"], ["record", "Touches"],
  ["calibrate", "Calibrate"], ["check", "Check"], ["export", "Use"],
];

const done = (short, why) => ({ state: "done", short, why });
const todo = (short, why) => ({ state: "todo", short, why });
const blocked = (short, why) => ({ state: "blocked", short, why });
const running = (short, why) => ({ state: "running", short, why });

/// Every step's state from the view `v` (null: no session open), the
/// status `s` and the running jobs.
function derive(v, s) {
  const robot = s && s.robot_connected, tablet = s && s.tablets > 0, camera = s && s.camera;
  const out = {};
  if (!v) {
    out.sessions = todo("none open", "create a session (New session) or pick one from the list");
    for (const [id] of STEPS.slice(1)) out[id] = blocked("needs a session", "open or create a session first (step 1)");
    return out;
  }
  out.sessions = done(`session ${v.info.id}`, "open");
  const captured = v.current_capture !== null && v.current_capture !== undefined;
  if (captured) out.capture = done(`capture ${v.current_capture}`, "a usable capture is in force; capture again to redo it");
  else if (!robot) out.capture = blocked("robot not connected", "the capture reads the hand pose from the robot: connect it");
  else if (!camera) out.capture = blocked("no camera", "no camera is connected: start the daemon with one");
  else if (v.captures.length) out.capture = todo("last one not usable", "go to the capture pose, then capture again (step 2)");
  else out.capture = todo("not captured yet", "put the arm at the capture pose and press Capture (step 2)");

  const n = v.touches.length, total = v.landmarks.length;
  const job = s && s.job;
  const auto = v.auto_touches ? v.auto_touches.length : 0;
  if (job === "collecting") out.record = running("collecting…", "the robot collects touches by itself");
  else if (!captured) out.record = blocked("needs a usable capture", "the touches need a capture that found the landmarks (step 2)");
  else if (n >= total) out.record = done(`${n} of ${total} recorded`, "every landmark is recorded; redo one from its row");
  else if (auto && n < MIN_TOUCHES) out.record = done(`${auto} automatic`, "the robot collected touches: Calibrate fits them with the 3-D model (step 4)");
  else out.record = todo(`${n} of ${total} recorded`, "select a landmark, jog the pen onto it with the yaw shown, record (step 3)");

  const latest = latestCalibration(v);
  const cal = latest && latest.rec;
  const q = state.quality && latest && !latest.three_d && state.quality.record.calibration_n === cal.n ? state.quality : null;
  if (state.fitting) out.calibrate = running("fitting…", "the fit and its quality report");
  else if (job === "calibrating") {
    out.calibrate = s.job_console === CONSOLE_ID
      ? running("fitting…", "the fit and its quality report")
      : running("fitting…", "a fit started from another console");
  }
  else if (n < MIN_TOUCHES && auto < MIN_TOUCHES && !cal) out.calibrate = blocked(`needs ${MIN_TOUCHES} touches (${n} so far)`, `a fit needs at least ${MIN_TOUCHES} recorded touches (step 3)`);
  else if (!cal) out.calibrate = todo("not calibrated yet", auto ? "press Calibrate: the 3-D model fits the automatic touches (step 4)" : "press Calibrate (step 4)");
  else if (latest.three_d && cal.quality) {
    const w = cal.quality.warnings;
    out.calibrate = { ...done(`3-D, ${fmt(cal.quality.expected_touch_error_mm, 2)} mm expected`,
      `calibration ${cal.n}, the 3-D model, valid from any pose: expected touching error (held-out, from poses the fit did not use)` + (w.length ? "; " + w.map((x) => x.message).join("; ") : "")), warn: w.length > 0 };
  } else if (latest.three_d) out.calibrate = done(`3-D, touches ${fmt(cal.residuals.touch_rms_mm, 3)} mm`, `calibration ${cal.n}, the 3-D model: valid from any pose (in-sample RMS at the touches)`);
  else if (q && q.fit_warnings.length) out.calibrate = { ...done(`poor fit: ${fmt(q.expected_mm, 2)} mm`, q.fit_warnings.join("; ")), warn: true };
  else out.calibrate = done(q ? `${fmt(q.expected_mm, 2)} mm expected` : `calibration ${cal.n}`,
    q ? "expected touching error over the area (held-out)" : "calibrated");

  const chk = v.checks[v.checks.length - 1];
  const c = state.checking;
  if (c) out.check = running(c.total ? `${c.done} of ${c.total} trials` : `${c.done} trials so far`, "the check");
  else if (!cal) out.check = blocked("needs a calibration", "the check touches the calibration's targets: calibrate first (step 4)");
  else if (!robot) out.check = blocked("robot not connected", "the check moves the robot: connect it");
  else if (!tablet) out.check = blocked("tablet not connected", "the check measures on the tablet: open the tablet page");
  else if (chk && chk.complete) out.check = done(`${fmt(chk.mean_mm, 2)} mm measured`, `check ${chk.check_no}: mean touching error measured on the tablet`);
  else out.check = todo(chk ? "last one stopped" : "not run yet", "press Run check: the robot touches every landmark by itself (step 5)");

  if (!cal) out.export = blocked("needs a calibration", "there is nothing to use before a calibration (step 4)");
  else out.export = todo(`calibration ${cal.n}`, "download calibration.json, or aim with the target endpoint (step 8)");
  return out;
}

function render() {
  const steps = derive(state.view, state.status);
  const ol = $("stepper").querySelector("ol");
  ol.innerHTML = "";
  // The next step: the first one not done and possible.
  const next = STEPS.find(([id]) => steps[id].state === "todo");
  for (const [id, name] of STEPS) {
    const st = steps[id];
    const shown = st.state === "todo" ? (next && next[0] === id ? "next" : "ready") : st.state;
    const li = document.createElement("li");
    li.dataset.step = id;
    li.dataset.state = shown;
    if (st.warn) li.dataset.warn = "true";
    if (shown === "next") li.setAttribute("aria-current", "step");
    li.innerHTML = `<a href="#${id}" title="${esc(st.why)}"><b>${esc(name)}</b><span>${esc(st.short)}</span></a>`;
    ol.appendChild(li);
  }
  const run = STEPS.find(([id]) => steps[id].state === "running");
  const line = $("next-step");
  const where = state.view ? `Session ${state.view.info.id} · ` : "";
  if (run) {
    const c = run[0] === "check" && state.checking;
    line.textContent = `${where}Running: ` + (c ? `the check, ${steps.check.short}` +
      (c.left_s !== null ? `, about ${Math.ceil(c.left_s)} s left` : "") : steps[run[0]].why) + ".";
    line.className = "busy";
  } else if (next) {
    line.textContent = `${where}Next: ${next[1].toLowerCase()}: ${steps[next[0]].why}.`;
    line.className = "";
  } else {
    // Nothing to do next but a step still not possible: say why.
    const stuck = STEPS.find(([id]) => steps[id].state === "blocked");
    line.textContent = stuck
      ? `${where}Not yet possible: ${stuck[1].toLowerCase()}: ${steps[stuck[0]].why}.`
      : `${where}Every step is done.`;
    line.className = "";
  }
}

onView(render);
onDisabled(render);
on("hello", render);
on("lagged", render);
