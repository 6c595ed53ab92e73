// Step 7, the drift check: Run drift check (disabled while it runs), each
// touch as it lands, the verdict, and a refusal in this section's own words
// (never a "running" line that stays).

import { $, action, api, base, esc, fmt, note, on, onView, state } from "./api.js";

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

onView((v) => {
  const d = v && v.drifts[v.drifts.length - 1];
  if (d) showDrift(d);
  else $("drift-result").innerHTML = "";
});

on("drift_trial", (e) => {
  if (e.session !== state.session) return;
  const t = e.trial, o = t.outcome;
  note("drift", `Drift check: landmark ${t.landmark_id} at ${fmt(t.target.phi_deg, 0)}°: ` +
    (o.status === "touched" ? `|Δ| = ${fmt(o.error_px)} px = ${fmt(o.error_mm, 3)} mm` : (o.status === "no_touch" ? "no touch" : o.reason)), "busy");
});

on("drift_done", (e) => { if (e.session === state.session) showDrift(e.record); });

action("drift-btn", "drift", async () => {
  note("drift", "Drift check running: the robot touches by itself; STOP halts it.", "busy");
  const d = await api("POST", `${base()}/drift`, { touches: Number($("drift-touches").value) });
  note("drift", "");
  showDrift(d);
});
