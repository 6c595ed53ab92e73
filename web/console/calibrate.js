// Step 4, calibrate: the fit's settings and button, its progress inline,
// the open session's latest calibration (scores, parameters, residuals,
// plots) and the quality report of its latest fitted calibration: first the
// one figure to trust, the expected touching error over the area
// (held-out), and a warning when the fit is poor; in-sample figures are
// labelled in-sample.

import { $, CONSOLE_ID, action, api, base, esc, fmt, latestCalibration, note, on, onDisabled, onView, refresh, refreshDisabled, say, state, url } from "./api.js";

let assessing = null;

async function showCalibration(rec, session) {
  const path = `/api/sessions/${session}/calibrations/${rec.n}`;
  const { calibration: c } = await api("GET", path);
  if (session !== state.session) return;
  const s1 = c.stage1, s2 = c.stage2;
  let html = `<p>Calibration ${rec.n} (${rec.model}, ${rec.landmarks.length} landmarks): ` +
    `in-sample fitness stage 1 F¹ = ${fmt(s1.score.total, 3)} mm (f1 ${fmt(s1.score.f1, 3)}, f2 ${fmt(s1.score.f2, 3)})` +
    (s2 ? `, stage 2 F² = ${fmt(s2.score.total, 3)} mm (f1 ${fmt(s2.score.f1, 3)}, f2 ${fmt(s2.score.f2, 3)})` : "") +
    `. In-sample touching error (on the fit's own landmarks) ${fmt(c.touch_error_stage1.mm, 3)} mm` +
    (c.touch_error_stage2 ? ` → ${fmt(c.touch_error_stage2.mm, 3)} mm after stage 2` : "") + ".</p>";
  html += "<table><thead><tr><th>parameter</th><th>value</th><th>unit</th></tr></thead><tbody>";
  for (const p of s1.parameters.concat(s2 ? s2.parameters : [])) html += `<tr><td>${esc(p.name)}</td><td>${fmt(p.value, 4)}</td><td>${esc(p.unit)}</td></tr>`;
  html += "</tbody></table>";
  html += "<table><thead><tr><th>id</th><th>in-sample |x^bi − x^bt| mm</th><th>in-sample |x^bi' − x^r'| mm</th></tr></thead><tbody>";
  for (const r of s1.residuals) html += `<tr><td>${r.id}</td><td>${fmt(r.camera_tablet_mm, 3)}</td><td>${fmt(r.hand_mm, 3)}</td></tr>`;
  html += "</tbody></table>";
  $("calibration-result").innerHTML = html;
  $("plots").innerHTML = ["camera-tablet", "hand-stage1", "hand-stage2"]
    .map((n) => `<img alt="${n}" src="${url(`${path}/plots/${n}.svg`)}">`).join("");
}

/// A 3-D calibration from its record: where the fit started, what it was
/// fitted on, the three relations, the residuals and noise levels.
function showCalibration3d(rec) {
  const p = rec.params, c = p.hand_to_camera, t = p.base_to_tablet, r = rec.residuals, nz = rec.noise;
  const pose = (x) => `${fmt(x.x, 2)}, ${fmt(x.y, 2)}, ${fmt(x.z, 2)} mm; ${fmt(x.rx, 3)}°, ${fmt(x.ry, 3)}°, ${fmt(x.rz, 3)}°`;
  let html = `<p id="calibration-3d">Calibration ${rec.n} (the 3-D model, valid from any pose; ${rec.counts[0]} camera points, ${rec.counts[1]} touches; ` +
    `started from ${rec.start === "touches" ? "the touches alone" : "the planar model"}): ` +
    `in-sample RMS ${fmt(r.touch_rms_mm, 3)} mm at the touches (${fmt(r.touch_plane_rms_mm, 3)} mm in the screen), ${fmt(r.camera_rms_mm, 3)} mm at the camera points.</p>`;
  html += "<table><thead><tr><th>relation</th><th>value</th></tr></thead><tbody>" +
    `<tr><td>camera in the hand</td><td>${pose(c)}</td></tr>` +
    `<tr><td>pen tip in the hand</td><td>${p.pen_tip.map((x) => fmt(x, 3)).join(", ")} mm</td></tr>` +
    `<tr><td>tablet in the base</td><td>${pose(t)}</td></tr>` +
    `<tr><td>noise (estimated)</td><td>pixel ${fmt(nz.pixel, 3)} px, depth ${fmt(nz.depth_mm, 3)} mm, touch ${fmt(nz.touch_plane_mm, 3)} mm in the screen, ${fmt(nz.touch_normal_mm, 3)} mm along its normal</td></tr>` +
    "</tbody></table>";
  if (rec.gauge) html += `<p class="key">${esc(rec.gauge)}</p>`;
  html += "<p>The check (step 5) aims at every landmark of the current capture with it; capture again from another pose first to check it from a pose the fit never used.</p>";
  $("calibration-result").innerHTML = html;
  $("plots").innerHTML = "";
  showQuality3d(rec);
}

/// A 3-D calibration's quality report (kept in its record): the one figure
/// to trust first, the held-out touching error from poses the fit did not
/// use, then the warnings, the captures one by one and the standard errors.
function showQuality3d(rec) {
  const q = rec.quality, head = $("expected-headline");
  state.quality = null;
  if (!q) {
    head.hidden = true;
    $("quality-result").innerHTML = rec.quality_error ? `<p class="warn">No quality report: ${esc(rec.quality_error)}</p>` : "";
    return;
  }
  const e = fmt(q.expected_touch_error_mm, 3);
  head.hidden = false;
  head.innerHTML = `Calibration ${rec.n}: expected touching error (held-out, from poses the fit did not use) <b>${e} mm</b>` +
    (q.warnings.length ? ' <span class="verdict-bad">see the warnings in its quality report</span>' : "");
  const f = q.camera_folds;
  const folds = f.by === "captures" ? `each of the ${f.k} captures in turn` : `the landmarks in ${f.k} folds (fewer than 3 captures)`;
  let html = `<h3>Quality of calibration ${rec.n}</h3>` +
    `<p id="expected-error" class="figure">Expected touching error on points seen and touched from poses the fit did not use (held-out): <b>${e} mm</b> (in-sample ${fmt(q.in_sample_touch_error_mm, 3)} mm).</p>` +
    `<p class="key">Held out: ${folds}, with the touches in ${q.touch_folds} folds (${q.refits} refits). RMS at the held-out camera points ${fmt(q.held_out_camera_rms_mm, 3)} mm, at the held-out touches ${fmt(q.held_out_touch_rms_mm, 3)} mm; the touches' own noise (${fmt(q.touch_noise_mm, 3)} mm per axis) is taken out of the expected error.</p>`;
  html += q.warnings.length
    ? `<ul id="quality3d-warnings" class="problems">${q.warnings.map((w) => `<li>${esc(w.message)}</li>`).join("")}</ul>`
    : "<p>No warnings: the poses vary enough and no sample was set aside.</p>";
  html += `<table class="quality-errors"><thead><tr><th>capture</th><th>landmarks</th><th>held-out mean, mm</th></tr></thead><tbody>` +
    q.per_capture.map((c) => `<tr><td>${c.capture + 1}</td><td>${c.landmarks}</td><td>${fmt(c.camera_mean_mm, 3)}</td></tr>`).join("") +
    "</tbody></table>";
  if (q.uncertainty.length) {
    html += `<table class="quality-se"><thead><tr><th>parameter</th><th>1σ</th></tr></thead><tbody>` +
      q.uncertainty.map((s) => `<tr><td>${esc(s.parameter)}</td><td>± ${fmt(s.stderr, 4)} ${esc(s.unit)}</td></tr>`).join("") +
      "</tbody></table>";
  }
  $("quality-result").innerHTML = html;
}

function showQuality(q, session) {
  if (session !== state.session) return;
  state.quality = q;
  refreshDisabled();
  const r = q.report, h = r.hold_out, x = r.expected.hull;
  const row = (name, m) => m ? `<tr><td>${name}</td><td>${fmt(m.mm, 3)} ± ${fmt(m.se_mm, 3)}</td><td>${fmt(m.px, 2)}</td><td>${fmt(m.max_mm, 3)}</td></tr>` : "";
  const scheme = h.scheme === "leave_one_out" ? "leave-one-out" : h.scheme.k_fold.k + "-fold";
  let html = `<h3>Quality of calibration ${q.record.calibration_n}</h3>` +
    `<p id="expected-error" class="figure">Expected touching error over the area (held-out): <b>${fmt(q.expected_mm, 3)} mm</b> (${fmt(q.expected_px, 2)} px)` +
    `${x.stage2 ? ", stages 1 + 2" : ", stage 1"}.</p>`;
  if (q.fit_warnings.length) {
    html += `<div id="fit-warnings" class="warn"><b>Poor fit:</b><ul>${q.fit_warnings.map((w) => `<li>${esc(w)}</li>`).join("")}</ul></div>`;
  }
  html += `<table class="quality-errors"><thead><tr><th>touching error</th><th>mm (mean ± SE)</th><th>px</th><th>max mm</th></tr></thead><tbody>` +
    row("expected over the area (held-out), stage 1", x.stage1) +
    row("expected over the area (held-out), stages 1 + 2", x.stage2) +
    row(`raw ${scheme} at the held-out landmarks, stage 1`, h.stage1) +
    row(`raw ${scheme} at the held-out landmarks, stages 1 + 2`, h.stage2) +
    `<tr><td>in-sample (on the fit's own landmarks)</td><td>${fmt(q.in_sample_mm, 3)}</td><td>${fmt(q.in_sample_px, 2)}</td><td></td></tr>` +
    `</tbody></table><p id="quality-advice">${esc(q.advice)}</p>`;
  const warns = r.warnings.filter((w) => !w.known);
  html += warns.length
    ? `<ul class="problems">${warns.map((w) => `<li>${esc(w.message)}</li>`).join("")}</ul>`
    : "<p>No identifiability warnings.</p>";
  // The figure again, named the same, above the calibration's details.
  const head = $("expected-headline");
  head.hidden = false;
  head.innerHTML = `Calibration ${q.record.calibration_n}: expected touching error over the area (held-out) <b>${fmt(q.expected_mm, 3)} mm</b>` +
    (q.fit_warnings.length ? ' <span class="verdict-bad">poor fit: see the warnings in its quality report</span>' : "");
  html += `<table class="quality-se"><thead><tr><th>stage-1 parameter</th><th>value</th><th>1σ</th></tr></thead><tbody>`;
  for (const p of r.stage1_uncertainty.parameters) {
    html += `<tr><td>${esc(p.name)}</td><td>${fmt(p.value, 3)} ${esc(p.unit)}</td><td>${p.se === null ? "not identifiable" : "± " + fmt(p.se, 3)}${p.at_bound ? " (at bound)" : ""}</td></tr>`;
  }
  html += "</tbody></table>";
  if (q.record.map_file) html += `<img id="quality-map" alt="predicted touching-error map" src="${url(`/api/sessions/${session}/calibrations/${q.record.calibration_n}/quality/map.svg`)}">`;
  $("quality-result").innerHTML = html;
}

onView((v) => {
  const latest = latestCalibration(v);
  const cal = latest && !latest.three_d ? latest.rec : null;
  const session = state.session;
  const auto = v && v.auto_touches && v.auto_touches.length;
  $("fit-kind").hidden = !auto;
  $("calibrate-report-line").hidden = !cal;
  if (cal) $("calibrate-report").href = url(`/api/sessions/${session}/calibrations/${cal.n}/report.html`);
  if (!latest) {
    $("calibration-result").textContent = v ? "Not calibrated yet." : "";
    $("plots").innerHTML = "";
  } else if (latest.three_d) {
    // A 3-D calibration's quality report comes with its record.
    showCalibration3d(latest.rec);
    return;
  } else {
    showCalibration(cal, session).catch((e) => say(e.message));
  }
  const fitted = v ? v.calibrations.filter((c) => !c.origin) : [];
  const lastFit = fitted[fitted.length - 1];
  if (lastFit && v.qualities.some((q) => q.calibration_n === lastFit.n)) {
    api("GET", `/api/sessions/${session}/calibrations/${lastFit.n}/quality`)
      .then((q) => showQuality(q, session), (e) => say(e.message));
  } else {
    state.quality = null;
    $("expected-headline").hidden = true;
    if (assessing !== session) $("quality-result").innerHTML = "";
  }
});

/// A fit this page did not start (another console's) runs: the button
/// waits, the step says so. This page's own fit is told by its number, not
/// by `fitting` alone: its job's events may come after the answer (a fit
/// refused at once), and would otherwise show as another console's and
/// then clear the refusal.
onDisabled(() => {
  const status = state.status;
  const job = status && status.job;
  const elsewhere = job === "calibrating" && !state.fitting && status.job_console !== CONSOLE_ID;
  $("calibrate-btn").disabled = state.fitting || elsewhere;
  if (elsewhere) {
    $("progress").hidden = false;
    note("calibrate", "A fit started from another console is running…", "busy");
  } else if (!state.fitting && !$("progress").hidden) {
    $("progress").hidden = true;
    $("progress-text").textContent = "";
    note("calibrate", "");
  }
});

on("progress", (e) => {
  if (e.session !== state.session) return;
  $("progress").hidden = false;
  $("progress-text").textContent = `stage ${e.stage}, generation ${e.generation}, best ${fmt(e.best, 4)} mm`;
});

on("assessing", (e) => {
  if (e.session !== state.session) return;
  assessing = e.session;
  $("quality-result").innerHTML = `<p class="busy">Assessing calibration ${e.calibration_n}: held-out refits, standard errors, the error map…</p>`;
});

on("assessed", (e) => {
  assessing = null;
  if (e.session === state.session) refresh();
});
on("calibrated", (e) => { if (e.session === state.session) refresh(); });
on("calibrated3d", (e) => { if (e.session === state.session) refresh(); });

action("calibrate-btn", "calibrate", async () => {
  const session = state.session;
  const path = base();
  const seed = $("seed").value.trim();
  if (seed === "" || !Number.isInteger(Number(seed)) || Number(seed) < 0) {
    throw new Error(`seed must be a whole number of 0 or more, not "${seed}"`);
  }
  $("progress").hidden = false;
  note("calibrate", "Fitting…", "busy");
  state.fitting = true;
  refreshDisabled();
  let r;
  try {
    r = await api("POST", `${path}/calibrate`, { model: $("model").value, stage2: $("stage2").checked, seed: Number(seed), console: CONSOLE_ID });
  } finally {
    state.fitting = false;
    $("progress").hidden = true;
    $("progress-text").textContent = "";
    assessing = null;
  }
  note("calibrate", `${r.fit === "3d" ? "3-D calibration" : "Calibration"} ${r.record.n} kept.`, "ok");
  if (r.quality) showQuality(r.quality, session);
  else if (r.quality_error) say(r.quality_error);
  await refresh();
});
