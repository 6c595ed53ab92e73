// Step 5, the check: its settings (refused in words when out of range, never
// replaced by a default), a warning before running it on a poor fit, Run
// check (disabled while it runs), its progress (n of N trials, time left)
// and the open session's latest report beside the figure to compare with.

import { $, action, api, base, esc, fmt, latestCalibration, note, on, onDisabled, onView, refresh, refreshDisabled, say, state } from "./api.js";

/// The expected touching error over the area (held-out) of the latest fit,
/// as a sentence to compare a check with ("" when not known).
function expected() {
  const q = state.quality;
  return q ? `expected touching error over the area (held-out) ${fmt(q.expected_mm, 3)} mm` : "";
}

function showWarning() {
  const q = state.quality, v = state.view;
  const cal = latestCalibration(v);
  const w = $("check-warning");
  const poor = q && cal && !cal.three_d && q.record.calibration_n === cal.n && q.fit_warnings.length;
  w.hidden = !poor;
  w.innerHTML = poor
    ? `<b>Calibration ${cal.n} is a poor fit:</b><ul>${q.fit_warnings.map((x) => `<li>${esc(x)}</li>`).join("")}</ul>` +
      "Better calibrate again first; a check of it measures that poor fit."
    : "";
}

function showProgress() {
  const c = state.checking;
  const p = $("check-progress");
  p.hidden = !c;
  if (!c) { $("check-progress-text").textContent = ""; return; }
  if (c.total) { p.max = c.total; p.value = c.done; } else p.removeAttribute("value");
  $("check-progress-text").textContent = (c.total ? `${c.done} of ${c.total} trials` : `${c.done} trials so far`) +
    (c.left_s !== null ? `, about ${Math.ceil(c.left_s)} s left` : "");
}

function showCheck(r) {
  const e = expected();
  let html = `<p>Check ${r.check_no}${r.complete ? "" : " (incomplete)"}: measured touching error ${fmt(r.mean_px, 2)} px = ${fmt(r.mean_mm, 3)} mm (mean)` +
    (e ? `; the fit's ${e}` : "") + ".</p>";
  html += "<table><thead><tr><th>id</th><th>touched / trials</th><th>mean px</th><th>mean mm</th><th>mean Δ px</th></tr></thead><tbody>";
  for (const l of r.landmarks) html += `<tr><td>${l.landmark_id}</td><td>${l.touched} / ${l.trials}</td><td>${fmt(l.mean_px)}</td><td>${fmt(l.mean_mm, 3)}</td><td>${fmt(l.mean_dx, 1)}, ${fmt(l.mean_dy, 1)}</td></tr>`;
  html += "</tbody></table>";
  const bad = r.trials.filter((t) => t.outcome.status !== "touched");
  if (bad.length) html += `<ul class="problems">${bad.map((t) => `<li>landmark ${t.landmark_id} trial ${t.trial + 1}: ${t.outcome.status === "no_touch" ? "no touch before the depth limit" : esc(t.outcome.reason)}</li>`).join("")}</ul>`;
  $("check-result").innerHTML = html;
}

onView((v) => {
  // The 3-D model has one stage: no choice of targets.
  const latest = latestCalibration(v);
  $("check-stage").parentElement.hidden = !!(latest && latest.three_d);
  const chk = v && v.checks[v.checks.length - 1];
  if (chk) showCheck(chk);
  else $("check-result").innerHTML = "";
});

onDisabled(() => {
  if (state.checking) $("check-btn").disabled = true;
  showWarning();
  showProgress();
});

/// The trials as typed: a whole number from 1 to 100, else a refusal.
function trials() {
  const raw = $("trials").value.trim();
  const n = Number(raw);
  if (raw === "" || !Number.isInteger(n) || n < 1 || n > 100) {
    throw new Error(`trials must be a whole number from 1 to 100, not "${raw}"`);
  }
  return n;
}

on("check_trial", (e) => {
  // A check this page did not start (another console, or this page
  // reloaded): followed from its trials, without a total.
  if (!state.checking && e.session === state.session) {
    state.checking = { session: e.session, no: e.trial.check_no, done: 0, total: null, started: null, left_s: null };
  }
  const c = state.checking;
  if (c && e.session === c.session && e.trial.check_no === c.no) {
    c.done += 1;
    if (c.total) c.left_s = (Date.now() - c.started) / c.done / 1000 * (c.total - c.done);
    refreshDisabled();
  }
  if (e.session !== state.session) return;
  const t = e.trial, o = t.outcome;
  const text = `Check: landmark ${t.landmark_id} trial ${t.trial + 1}: ` +
    (o.status === "touched" ? `|Δ| = ${fmt(o.error_px)} px = ${fmt(o.error_mm, 3)} mm` : o.status === "no_touch" ? "no touch before the depth limit" : o.reason);
  note("check", text, "busy");
});

on("check_done", (e) => {
  state.checking = null;
  if (state.status) state.status.job = null;
  $("check-btn").disabled = false;
  refreshDisabled();
  if (e.session !== state.session) return;
  showCheck(e.report);
  const text = e.report.complete ? "Check finished." : "Check stopped: the arm is halted.";
  say(text, e.report.complete);
  note("check", text, e.report.complete ? "ok" : "bad");
  refresh().catch((err) => say(err.message));
});

action("check-btn", "check", async () => {
  const settings = { trials: trials(), stage: $("check-stage").value };
  const r = await api("POST", `${base()}/check`, { settings });
  // Trials that arrived before this answer are already counted.
  const c = state.checking;
  const done = c && c.session === state.session && c.no === r.check_no ? c.done : 0;
  state.checking = { session: state.session, no: r.check_no, done, total: r.targets.length * settings.trials, started: Date.now(), left_s: null };
  const text = `Check ${r.check_no} started on ${r.targets.length} landmarks.`;
  say(text, true);
  note("check", text, "busy");
});
