// The operator console: plain JS, no build step. Talks to the daemon's REST
// API (same origin, token in the query in LAN mode) and listens to
// /ws/console for live events. Every refusal is shown as the daemon worded it.
"use strict";

const Q = window.TABLETCAL_QUERY || "";
const $ = (id) => document.getElementById(id);
const state = { session: null, view: null, active: null, status: null, penStep: null, busy: null };

function url(path) { return path + Q; }

function say(text, info) {
  const m = $("message");
  m.textContent = text;
  m.className = info ? "info" : "";
  m.hidden = !text;
}

async function api(method, path, body) {
  const res = await fetch(url(path), {
    method,
    headers: body === undefined ? {} : { "Content-Type": "application/json" },
    body: body === undefined ? undefined : JSON.stringify(body),
  });
  const text = await res.text();
  let data = null;
  try { data = text ? JSON.parse(text) : null; } catch (_) { data = text; }
  if (!res.ok) {
    const why = data && data.error ? data.error : (typeof data === "string" && data) || res.statusText;
    throw new Error(why);
  }
  return data;
}

async function act(fn) {
  try { say(""); await fn(); } catch (e) { say(e.message); }
}

function fmt(v, d = 2) { return v === null || v === undefined ? "–" : Number(v).toFixed(d); }

function showStatus(s) {
  state.status = s;
  const set = (id, text, ok) => { const el = $(id); el.textContent = text; el.className = ok ? "ok" : "bad"; };
  set("dev-robot", s.robot_connected ? "robot: connected" : "robot: not connected", s.robot_connected);
  set("dev-camera", s.camera ? "camera: " + s.camera : "camera: not connected", !!s.camera);
  set("dev-tablet", s.tablets ? `tablet: ${s.tablets} connected` : "tablet: not connected", s.tablets > 0);
  showPose(s.hand_pose, s.robot_error);
  $("jog-btn").hidden = !s.simulated_operator;
  $("pen-jog-btn").hidden = !s.simulated_operator;
  if (s.tablet_token) {
    const u = `${location.origin}/tablet?token=${s.tablet_token}`;
    $("tablet-url").href = u;
    $("tablet-url").textContent = u;
    $("tablet-hint").textContent = "(open this on the tablet; the token changes at every start)";
  }
}

function showPose(p, err) {
  const el = $("dev-pose");
  if (p) {
    el.textContent = `hand: x ${fmt(p.x)} y ${fmt(p.y)} z ${fmt(p.z)} · rx ${fmt(p.rx, 1)} ry ${fmt(p.ry, 1)} rz ${fmt(p.rz, 1)}`;
    el.className = "ok";
  } else {
    el.textContent = err ? "hand: " + err : "hand: –";
    el.className = err ? "bad" : "";
  }
}

async function loadSessions(select) {
  const list = await api("GET", "/api/sessions");
  const sel = $("session-list");
  sel.innerHTML = "";
  for (const s of list) {
    const o = document.createElement("option");
    o.value = s.id;
    o.textContent = s.id + (s.label ? " – " + s.label : "");
    sel.appendChild(o);
  }
  const pick = select || (list.length ? list[list.length - 1].id : null);
  if (pick) { sel.value = pick; await openSession(pick); }
}

async function openSession(id) {
  state.session = id;
  state.view = await api("GET", `/api/sessions/${id}`);
  render();
}

function render() {
  const v = state.view;
  if (!v) return;
  const base = `/api/sessions/${v.info.id}`;
  $("export-dataset").href = url(base + "/dataset.json");
  $("export-calibration").href = url(base + "/calibration.json");
  // Capture.
  const cur = v.captures.find((c) => c.n === v.current_capture) || v.captures[v.captures.length - 1];
  if (cur) {
    $("capture-overlay").src = url(`${base}/captures/${cur.n}/overlay.png`);
    $("capture-overlay").hidden = false;
    const p = cur.capture_pose;
    let html = `Capture ${cur.n}: ${cur.landmarks.length} landmarks found at (${fmt(p.x)}, ${fmt(p.y)}, ${fmt(p.z)}).`;
    if (cur.problems.length) html += `<ul class="problems">${cur.problems.map((x) => `<li>${esc(x)}</li>`).join("")}</ul>`;
    $("capture-result").innerHTML = html;
  }
  // Landmarks.
  const tb = $("landmarks").querySelector("tbody");
  tb.innerHTML = "";
  for (const row of v.landmarks) {
    const tr = document.createElement("tr");
    if (state.active && state.active.id === row.id) tr.className = "active";
    const t = v.touches.find((x) => x.landmark_id === row.id);
    tr.innerHTML = `<td>${row.active.index}</td><td>${row.id}</td><td>${fmt(row.x, 0)}, ${fmt(row.y, 0)}</td>` +
      `<td>${fmt(row.active.phi_deg, 1)}° (RZ ${fmt(row.active.rz_deg, 1)}°)</td>` +
      `<td>${t ? `Δ (${fmt(t.delta.dx, 1)}, ${fmt(t.delta.dy, 1)}) px` : "–"}</td><td></td>`;
    const b = document.createElement("button");
    b.textContent = t ? "Redo" : "Select";
    b.onclick = () => act(async () => {
      state.active = await api("POST", `${base}/landmark`, { landmark_id: row.id });
      showActive();
      render();
    });
    tr.lastChild.appendChild(b);
    tb.appendChild(tr);
  }
  // Calibrations.
  const cal = v.calibrations[v.calibrations.length - 1];
  if (cal) showCalibration(cal);
  const fitted = v.calibrations.filter((c) => !c.origin);
  const lastFit = fitted[fitted.length - 1];
  if (lastFit && v.qualities.some((q) => q.calibration_n === lastFit.n)) {
    api("GET", `${base}/calibrations/${lastFit.n}/quality`).then(showQuality, (e) => say(e.message));
  } else if (state.busy !== "quality") {
    $("quality-result").innerHTML = "";
  }
  const chk = v.checks[v.checks.length - 1];
  if (chk) showCheck(chk);
  renderPen(v, base);
  const d = v.drifts[v.drifts.length - 1];
  if (d) showDrift(d);
}

function renderPen(v, base) {
  const start = v.pen_starts[v.pen_starts.length - 1];
  const tb = $("pen-steps").querySelector("tbody");
  tb.innerHTML = "";
  if (!start) { $("pen-result").textContent = ""; return; }
  start.steps.forEach((st, k) => {
    const t = v.pen_touches.find((x) => x.step === k);
    const tr = document.createElement("tr");
    if (state.penStep === k) tr.className = "active";
    tr.innerHTML = `<td>${k + 1}</td><td>${st.landmark_id}</td><td>${fmt(st.phi_deg, 1)}° (RZ ${fmt(180 - st.phi_deg, 1)}°)</td>` +
      `<td>${t ? `(${fmt(t.delta.dx, 1)}, ${fmt(t.delta.dy, 1)}) px` : "–"}</td><td></td>`;
    const b = document.createElement("button");
    b.textContent = t ? "Redo" : "Select";
    b.className = "pen-select";
    b.onclick = () => act(async () => {
      state.active = await api("POST", `${base}/pen/select`, { step: k });
      state.penStep = k;
      showActive();
      $("pen-record-btn").disabled = false;
      render();
    });
    tr.lastChild.appendChild(b);
    tb.appendChild(tr);
  });
  const fit = v.pen_fits.filter((f) => f.pen_no === start.pen_no).pop();
  if (fit) showPenFit(fit);
  else $("pen-result").innerHTML = `<p>Pen re-calibration ${start.pen_no} of calibration ${start.base_calibration_n}: ` +
    `${v.pen_touches.length} of ${start.steps.length} touches recorded.</p>`;
}

function showPenFit(r) {
  const f = r.fit;
  $("pen-result").innerHTML =
    `<p>New pen (calibration ${r.calibration_n}, from calibration ${r.base_calibration_n}): ` +
    `x<sub>p</sub> ${fmt(f.pen[0], 3)} ± ${fmt(f.standard_error[0], 3)} mm, y<sub>p</sub> ${fmt(f.pen[1], 3)} ± ${fmt(f.standard_error[1], 3)} mm ` +
    `(was ${fmt(f.previous_pen[0], 3)}, ${fmt(f.previous_pen[1], 3)} mm). ` +
    `Residual touching error ${fmt(f.mean_mm, 3)} mm over ${f.residuals_mm.length} touches spanning ${fmt(f.yaw_spread_deg, 0)}° of yaw ` +
    `(${f.residuals_mm.map((x) => fmt(x, 3)).join(", ")} mm). The check and the target endpoint now use calibration ${r.calibration_n}.</p>`;
}

function showQuality(q) {
  const r = q.report, h = r.hold_out;
  const row = (name, m) => m ? `<tr><td>${name}</td><td>${fmt(m.mm, 3)} ± ${fmt(m.se_mm, 3)}</td><td>${fmt(m.px, 2)}</td></tr>` : "";
  let html = `<h3>Quality of calibration ${q.record.calibration_n}</h3>` +
    `<table class="quality-errors"><thead><tr><th>touching error</th><th>mm</th><th>px</th></tr></thead><tbody>` +
    row(`held-out (${h.scheme === "leave_one_out" ? "leave-one-out" : h.scheme.k_fold.k + "-fold"}), stage 1`, h.stage1) +
    row("held-out, stages 1 + 2", h.stage2) +
    `<tr><td>in-sample (the fit's own landmarks)</td><td>${fmt(q.in_sample_mm, 3)}</td><td>${fmt(q.in_sample_px, 2)}</td></tr>` +
    `</tbody></table><p id="quality-advice">${esc(q.advice)}</p>`;
  const warns = r.warnings.filter((w) => !w.known);
  html += warns.length
    ? `<ul class="problems">${warns.map((w) => `<li>${esc(w.message)}</li>`).join("")}</ul>`
    : "<p>No identifiability warnings.</p>";
  html += `<table class="quality-se"><thead><tr><th>stage-1 parameter</th><th>value</th><th>1σ</th></tr></thead><tbody>`;
  for (const p of r.stage1_uncertainty.parameters) {
    html += `<tr><td>${esc(p.name)}</td><td>${fmt(p.value, 3)} ${esc(p.unit)}</td><td>${p.se === null ? "not identifiable" : "± " + fmt(p.se, 3)}${p.at_bound ? " (at bound)" : ""}</td></tr>`;
  }
  html += "</tbody></table>";
  if (q.record.map_file) html += `<img id="quality-map" alt="predicted touching-error map" src="${url(`/api/sessions/${state.session}/calibrations/${q.record.calibration_n}/quality/map.svg`)}">`;
  $("quality-result").innerHTML = html;
}

function showDrift(d) {
  let html = `<p>Drift check ${d.drift_no} of calibration ${d.calibration_n}` +
    (d.capture_n ? ` (with capture ${d.capture_n})` : " (no fresh capture: camera not checked)") + ":</p>";
  if (d.report) {
    html += `<p class="${d.report.holds ? "verdict-ok" : "verdict-bad"}" id="drift-verdict">${d.report.holds ? "The calibration holds." : "Something moved."}</p>`;
    html += `<ul>${d.report.verdict.map((x) => `<li>${esc(x)}</li>`).join("")}</ul>`;
  } else {
    html += `<p class="problems" id="drift-verdict">${esc(d.error || "no verdict")}</p>`;
  }
  html += "<table><thead><tr><th>landmark</th><th>yaw φ</th><th>|Δ| px</th><th>|Δ| mm</th></tr></thead><tbody>";
  for (const t of d.trials) {
    const o = t.outcome;
    html += `<tr><td>${t.landmark_id}</td><td>${fmt(t.target.phi_deg, 0)}°</td>` +
      (o.status === "touched" ? `<td>${fmt(o.error_px)}</td><td>${fmt(o.error_mm, 3)}</td>` : `<td colspan="2">${o.status === "no_touch" ? "no touch" : esc(o.reason)}</td>`) + "</tr>";
  }
  html += "</tbody></table>";
  $("drift-result").innerHTML = html;
}

function esc(s) { return String(s).replace(/[&<>]/g, (c) => ({ "&": "&amp;", "<": "&lt;", ">": "&gt;" }[c])); }

function showActive() {
  const a = state.active;
  $("active").textContent = a
    ? `Landmark ${a.id} (m = ${a.index}): jog the pen onto it with hand yaw φ = ${fmt(a.phi_deg, 1)}° (DENSO RZ = ${fmt(a.rz_deg, 1)}°).`
    : "No landmark selected.";
  $("record-btn").disabled = !a;
  $("touch").textContent = "Last touch: none";
}

async function showCalibration(rec) {
  const base = `/api/sessions/${state.session}/calibrations/${rec.n}`;
  const { calibration: c } = await api("GET", base);
  const s1 = c.stage1, s2 = c.stage2;
  let html = `<p>Calibration ${rec.n} (${rec.model}, ${rec.landmarks.length} landmarks): ` +
    `stage 1 F¹ = ${fmt(s1.score.total, 3)} mm (f1 ${fmt(s1.score.f1, 3)}, f2 ${fmt(s1.score.f2, 3)})` +
    (s2 ? `, stage 2 F² = ${fmt(s2.score.total, 3)} mm (f1 ${fmt(s2.score.f1, 3)}, f2 ${fmt(s2.score.f2, 3)})` : "") +
    `. Predicted touching error ${fmt(c.touch_error_stage1.mm, 3)} mm` +
    (c.touch_error_stage2 ? ` → ${fmt(c.touch_error_stage2.mm, 3)} mm after stage 2` : "") + ".</p>";
  html += "<table><thead><tr><th>parameter</th><th>value</th><th>unit</th></tr></thead><tbody>";
  for (const p of s1.parameters.concat(s2 ? s2.parameters : [])) html += `<tr><td>${esc(p.name)}</td><td>${fmt(p.value, 4)}</td><td>${esc(p.unit)}</td></tr>`;
  html += "</tbody></table>";
  html += "<table><thead><tr><th>id</th><th>|x^bi − x^bt| mm</th><th>|x^bi' − x^r'| mm</th></tr></thead><tbody>";
  for (const r of s1.residuals) html += `<tr><td>${r.id}</td><td>${fmt(r.camera_tablet_mm, 3)}</td><td>${fmt(r.hand_mm, 3)}</td></tr>`;
  html += "</tbody></table>";
  $("calibration-result").innerHTML = html;
  $("plots").innerHTML = ["camera-tablet", "hand-stage1", "hand-stage2"]
    .map((n) => `<img alt="${n}" src="${url(`${base}/plots/${n}.svg`)}">`).join("");
}

function showCheck(r) {
  let html = `<p>Check ${r.check_no}${r.complete ? "" : " (incomplete)"}: mean touching error ${fmt(r.mean_px, 2)} px = ${fmt(r.mean_mm, 3)} mm.</p>`;
  html += "<table><thead><tr><th>id</th><th>touched / trials</th><th>mean px</th><th>mean mm</th><th>mean Δ px</th></tr></thead><tbody>";
  for (const l of r.landmarks) html += `<tr><td>${l.landmark_id}</td><td>${l.touched} / ${l.trials}</td><td>${fmt(l.mean_px)}</td><td>${fmt(l.mean_mm, 3)}</td><td>${fmt(l.mean_dx, 1)}, ${fmt(l.mean_dy, 1)}</td></tr>`;
  html += "</tbody></table>";
  const bad = r.trials.filter((t) => t.outcome.status !== "touched");
  if (bad.length) html += `<ul class="problems">${bad.map((t) => `<li>landmark ${t.landmark_id} trial ${t.trial + 1}: ${t.outcome.status === "no_touch" ? "no touch before the depth limit" : esc(t.outcome.reason)}</li>`).join("")}</ul>`;
  $("check-result").innerHTML = html;
}

function onEvent(e) {
  switch (e.type) {
    case "hello": case "lagged": showStatus(e.status); break;
    case "pose": showPose(e.pose, e.error); break;
    case "touch": {
      const d = e.touch.delta;
      $("touch").textContent = d
        ? `Last touch: Δ = (${fmt(d.dx, 1)}, ${fmt(d.dy, 1)}) px = (${fmt(d.dx_mm, 2)}, ${fmt(d.dy_mm, 2)}) mm from landmark ${d.landmark_id}`
        : `Last touch at (${fmt(e.touch.contact.x, 1)}, ${fmt(e.touch.contact.y, 1)}) px (no landmark selected)`;
      break;
    }
    case "landmark": state.active = e.landmark; showActive(); break;
    case "captured": case "recorded": case "calibrated": case "pen_started": case "pen_recorded": case "pen_fitted":
      if (e.session === state.session) openSession(state.session);
      break;
    case "assessing":
      state.busy = "quality";
      $("quality-result").innerHTML = `<p class="busy">Assessing calibration ${e.calibration_n}: held-out refits, standard errors, the error map…</p>`;
      break;
    case "assessed":
      state.busy = null;
      if (e.session === state.session) openSession(state.session);
      break;
    case "drift_trial": {
      const t = e.trial, o = t.outcome;
      $("drift-result").innerHTML = `<p class="busy">Drift check: landmark ${t.landmark_id} at ${fmt(t.target.phi_deg, 0)}°: ` +
        (o.status === "touched" ? `|Δ| = ${fmt(o.error_px)} px = ${fmt(o.error_mm, 3)} mm` : esc(o.status === "no_touch" ? "no touch" : o.reason)) + "</p>";
      break;
    }
    case "drift_done": if (e.session === state.session) showDrift(e.record); break;
    case "progress":
      $("progress").hidden = false;
      $("progress-text").textContent = `stage ${e.stage}, generation ${e.generation}, best ${fmt(e.best, 4)} mm`;
      break;
    case "check_trial": {
      const t = e.trial, o = t.outcome;
      say(`Check: landmark ${t.landmark_id} trial ${t.trial + 1}: ` +
        (o.status === "touched" ? `|Δ| = ${fmt(o.error_px)} px = ${fmt(o.error_mm, 3)} mm` : o.status === "no_touch" ? "no touch before the depth limit" : o.reason), true);
      break;
    }
    case "check_done": showCheck(e.report); say(e.report.complete ? "Check finished." : "Check stopped: the arm is halted.", e.report.complete); break;
    case "error": say(e.message); break;
  }
}

function connect() {
  const proto = location.protocol === "https:" ? "wss:" : "ws:";
  const ws = new WebSocket(`${proto}//${location.host}/ws/console${Q}`);
  ws.onmessage = (m) => onEvent(JSON.parse(m.data));
  ws.onclose = () => { say("Lost the connection to the daemon; reconnecting…"); setTimeout(connect, 1000); };
  ws.onopen = () => { if ($("message").textContent.startsWith("Lost")) say(""); };
}

$("session-new").onclick = () => act(async () => {
  const s = await api("POST", "/api/sessions", { label: $("session-label").value || null });
  await loadSessions(s.id);
});
$("session-list").onchange = (e) => act(() => openSession(e.target.value));
$("capture-btn").onclick = () => act(async () => {
  const c = await api("POST", `/api/sessions/${state.session}/capture`);
  say(c.problems.length ? "Capture kept, but: " + c.problems.join("; ") : `Capture ${c.n}: every landmark found.`, !c.problems.length);
  await openSession(state.session);
});
$("record-btn").onclick = () => act(async () => {
  const t = await api("POST", `/api/sessions/${state.session}/record`, { landmark_id: state.active.id });
  say(`Recorded landmark ${t.landmark_id} (sample ${t.n}).`, true);
  await openSession(state.session);
});
$("jog-btn").onclick = () => act(async () => {
  if (!state.active) throw new Error("select a landmark first");
  await api("POST", `/api/sessions/${state.session}/jog`, { landmark_id: state.active.id });
});
$("calibrate-btn").onclick = () => act(async () => {
  $("progress").hidden = false;
  $("calibrate-btn").disabled = true;
  let r;
  try {
    r = await api("POST", `/api/sessions/${state.session}/calibrate`, {
      model: $("model").value, stage2: $("stage2").checked, seed: Number($("seed").value) || 0,
    });
  } finally { $("progress").hidden = true; $("calibrate-btn").disabled = false; state.busy = null; }
  if (r.quality) showQuality(r.quality);
  else if (r.quality_error) say(r.quality_error);
  await openSession(state.session);
});
$("pen-source").onchange = () => {
  const src = $("pen-source").value;
  $("pen-session-label").hidden = src !== "session";
  $("pen-file").hidden = src !== "file";
};
$("pen-start-btn").onclick = () => act(async () => {
  const src = $("pen-source").value;
  const body = { touches: Number($("pen-touches").value) || 3 };
  const n = $("pen-calibration").value.trim();
  if (n) body.calibration = Number(n);
  if (src === "session") body.session = $("pen-session").value.trim();
  if (src === "file") {
    const f = $("pen-file").files[0];
    if (!f) throw new Error("choose a calibration file first");
    body.calibration_json = JSON.parse(await f.text());
  }
  const s = await api("POST", `/api/sessions/${state.session}/pen/start`, body);
  state.penStep = null;
  say(`Pen re-calibration ${s.pen_no}: touch ${s.steps.length} landmarks at the yaws shown.`, true);
  await openSession(state.session);
});
$("pen-record-btn").onclick = () => act(async () => {
  if (state.penStep === null) throw new Error("select a step first");
  const t = await api("POST", `/api/sessions/${state.session}/pen/record`, { step: state.penStep });
  say(`Recorded step ${t.step + 1} (landmark ${t.touch.target.landmark}).`, true);
  await openSession(state.session);
});
$("pen-jog-btn").onclick = () => act(async () => {
  if (state.penStep === null) throw new Error("select a step first");
  await api("POST", `/api/sessions/${state.session}/pen/jog`, { step: state.penStep });
});
$("pen-fit-btn").onclick = () => act(async () => {
  const r = await api("POST", `/api/sessions/${state.session}/pen/fit`);
  showPenFit(r.record);
  say(`New pen kept as calibration ${r.calibration.n}.`, true);
  await openSession(state.session);
});
$("drift-btn").onclick = () => act(async () => {
  $("drift-btn").disabled = true;
  $("drift-result").innerHTML = `<p class="busy">Drift check running: the robot touches by itself; STOP halts it.</p>`;
  try {
    const d = await api("POST", `/api/sessions/${state.session}/drift`, { touches: Number($("drift-touches").value) });
    showDrift(d);
  } finally { $("drift-btn").disabled = false; }
});
$("check-btn").onclick = () => act(async () => {
  const settings = { trials: Number($("trials").value) || 5, stage: $("check-stage").value };
  const r = await api("POST", `/api/sessions/${state.session}/check`, { settings });
  say(`Check ${r.check_no} started on ${r.targets.length} landmarks.`, true);
});
$("stop").onclick = () => act(async () => { await api("POST", "/api/stop"); say("Halted."); });

connect();
act(async () => { showStatus(await api("GET", "/api/console/status")); await loadSessions(); });
