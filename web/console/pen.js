// Step 6, a new pen after a tool change: where the earlier calibration comes
// from, the planned steps of the open session's latest pen re-calibration,
// their touches and the fit.

import { $, action, api, base, fmt, note, on, onDisabled, onView, refresh, say, state } from "./api.js";

let penStep = null;

function showPenFit(r) {
  const f = r.fit;
  $("pen-result").innerHTML =
    `<p>New pen (calibration ${r.calibration_n}, from calibration ${r.base_calibration_n}): ` +
    `x<sub>p</sub> ${fmt(f.pen[0], 3)} ± ${fmt(f.standard_error[0], 3)} mm, y<sub>p</sub> ${fmt(f.pen[1], 3)} ± ${fmt(f.standard_error[1], 3)} mm ` +
    `(was ${fmt(f.previous_pen[0], 3)}, ${fmt(f.previous_pen[1], 3)} mm). ` +
    `Residual of the pen fit ${fmt(f.mean_mm, 3)} mm over ${f.residuals_mm.length} touches spanning ${fmt(f.yaw_spread_deg, 0)}° of yaw ` +
    `(${f.residuals_mm.map((x) => fmt(x, 3)).join(", ")} mm). The check and the target endpoint now use calibration ${r.calibration_n}.</p>`;
}

onDisabled(() => { $("pen-record-btn").disabled = penStep === null; });

onView((v) => {
  const tb = $("pen-steps").querySelector("tbody");
  tb.innerHTML = "";
  const start = v && v.pen_starts[v.pen_starts.length - 1];
  if (!start) { penStep = null; $("pen-result").textContent = ""; return; }
  start.steps.forEach((st, k) => {
    const t = v.pen_touches.find((x) => x.step === k);
    const tr = document.createElement("tr");
    if (penStep === k) tr.className = "active";
    tr.innerHTML = `<td>${k + 1}</td><td>${st.landmark_id}</td><td>${fmt(st.phi_deg, 1)}° (RZ ${fmt(180 - st.phi_deg, 1)}°)</td>` +
      `<td>${t ? `(${fmt(t.delta.dx, 1)}, ${fmt(t.delta.dy, 1)}) px` : "–"}</td><td></td>`;
    const b = document.createElement("button");
    b.textContent = t ? "Redo" : "Select";
    b.className = "pen-select";
    action(b, "pen", async () => {
      state.active = await api("POST", `${base()}/pen/select`, { step: k });
      penStep = k;
      await refresh();
    });
    tr.lastChild.appendChild(b);
    tb.appendChild(tr);
  });
  const fit = v.pen_fits.filter((f) => f.pen_no === start.pen_no).pop();
  if (fit) showPenFit(fit);
  else $("pen-result").innerHTML = `<p>Pen re-calibration ${start.pen_no} of calibration ${start.base_calibration_n}: ` +
    `${v.pen_touches.length} of ${start.steps.length} touches recorded.</p>`;
});

on("pen_started", (e) => { if (e.session === state.session) refresh(); });
on("pen_recorded", (e) => { if (e.session === state.session) refresh(); });
on("pen_fitted", (e) => { if (e.session === state.session) refresh(); });

$("pen-source").addEventListener("change", () => {
  const src = $("pen-source").value;
  $("pen-session-label").hidden = src !== "session";
  $("pen-file").hidden = src !== "file";
});

action("pen-start-btn", "pen", async () => {
  const src = $("pen-source").value;
  const raw = $("pen-touches").value.trim();
  const touches = Number(raw);
  if (raw === "" || !Number.isInteger(touches) || touches < 2 || touches > 9) {
    throw new Error(`touches must be a whole number from 2 to 9, not "${raw}"`);
  }
  const body = { touches };
  const n = $("pen-calibration").value.trim();
  if (n) body.calibration = Number(n);
  if (src === "session") body.session = $("pen-session").value.trim();
  if (src === "file") {
    const f = $("pen-file").files[0];
    if (!f) throw new Error("choose a calibration file first");
    body.calibration_json = JSON.parse(await f.text());
  }
  const s = await api("POST", `${base()}/pen/start`, body);
  penStep = null;
  say(`Pen re-calibration ${s.pen_no}: touch ${s.steps.length} landmarks at the yaws shown.`, true);
  await refresh();
});

action("pen-record-btn", "pen", async () => {
  if (penStep === null) throw new Error("select a step first");
  const t = await api("POST", `${base()}/pen/record`, { step: penStep });
  say(`Recorded step ${t.step + 1} (landmark ${t.touch.target.landmark}).`, true);
  await refresh();
});

action("pen-jog-btn", "pen", async () => {
  if (penStep === null) throw new Error("select a step first");
  await api("POST", `${base()}/pen/jog`, { step: penStep });
});

action("pen-fit-btn", "pen", async () => {
  const r = await api("POST", `${base()}/pen/fit`);
  showPenFit(r.record);
  say(`New pen kept as calibration ${r.calibration.n}.`, true);
  note("pen", `New pen kept as calibration ${r.calibration.n}.`, "ok");
  await refresh();
});
