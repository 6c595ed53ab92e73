// Step 3, by the robot: "Collect touches automatically" with its settings,
// its progress inline (n of N, time left; the button waits meanwhile), the
// touches drawn on a map of the screen as they land (the landmarks as rings,
// the four that find the screen in orange), and what the run found.

import { $, action, api, base, fmt, note, on, onDisabled, onView, refresh, refreshDisabled, state } from "./api.js";

/// The run in progress, whichever console started it: { done, of, eta_s }.
let run = null;
/// The open session's automatic touches, as recorded.
let touches = [];

const SVG = "http://www.w3.org/2000/svg";

function draw() {
  const svg = $("auto-map");
  const v = state.view;
  svg.innerHTML = "";
  const shown = !!v && (touches.length > 0 || !!run);
  svg.hidden = !shown;
  $("auto-map-key").hidden = !shown;
  if (!shown) return;
  const pts = v.landmarks.map((l) => [l.x, l.y]).concat(touches.map((t) => [t.contact.x, t.contact.y]));
  const xs = pts.map((p) => p[0]), ys = pts.map((p) => p[1]);
  const pad = 60;
  const x0 = Math.min(...xs) - pad, y0 = Math.min(...ys) - pad;
  const w = Math.max(...xs) - x0 + pad, h = Math.max(...ys) - y0 + pad;
  svg.setAttribute("viewBox", `${x0} ${y0} ${w} ${h}`);
  const add = (tag, attrs) => {
    const el = document.createElementNS(SVG, tag);
    for (const [k, val] of Object.entries(attrs)) el.setAttribute(k, val);
    svg.appendChild(el);
    return el;
  };
  for (const l of v.landmarks) add("circle", { class: "landmark", cx: l.x, cy: l.y, r: 9 });
  for (const t of touches) {
    const dot = add("circle", { class: "contact" + (t.bootstrap ? " bootstrap" : ""), cx: t.contact.x, cy: t.contact.y, r: 6 });
    const title = document.createElementNS(SVG, "title");
    title.textContent = `touch ${t.n}: (${fmt(t.contact.x, 1)}, ${fmt(t.contact.y, 1)}) px, φ ${fmt(t.phi_deg, 1)}°`;
    dot.appendChild(title);
  }
}

function showProgress() {
  const bar = $("auto-progress"), text = $("auto-progress-text");
  bar.hidden = !run;
  if (!run) { text.textContent = ""; return; }
  bar.max = run.of || 1;
  bar.value = run.done;
  text.textContent = `${run.done} of ${run.of} touches` + (run.eta_s !== null ? `, about ${Math.ceil(run.eta_s)} s left` : "");
}

function showCount() {
  const runs = new Set(touches.map((t) => t.run)).size;
  $("auto-count").textContent = touches.length
    ? `${touches.length} automatic touches kept in this session (${runs} run${runs === 1 ? "" : "s"}).`
    : "";
}

onView((v) => {
  touches = v ? v.auto_touches.slice() : [];
  draw();
  showCount();
});

onDisabled(() => {
  const job = state.status && state.status.job;
  // A run started elsewhere shows too; one whose job has ended is over
  // (even if its last event was missed).
  if (job === "collecting") {
    if (!run) run = { done: 0, of: 0, eta_s: null };
    run.seen = true;
  } else if (run && run.seen) {
    run = null;
  }
  $("auto-btn").disabled = !state.session || !!run || (job !== null && job !== undefined);
  showProgress();
});

on("auto_touch", (e) => {
  if (e.session !== state.session) return;
  const p = e.progress;
  if (p.kind === "touch") {
    run = { done: p.done, of: p.of, eta_s: p.eta_s };
    touches.push(p.record);
    draw();
    showCount();
  } else if (p.kind === "missed") {
    note("autotouch", `No contact at (${fmt(p.aim.x, 0)}, ${fmt(p.aim.y, 0)}) px down to ${fmt(p.depth_mm, 1)} mm below the expected glass` +
      (p.retried ? "; it is tried again later." : "."), "busy");
  } else if (p.kind === "dropped") {
    note("autotouch", `Touch ${p.n} is left out of the fit: its contact is ${fmt(p.misfit_mm, 2)} mm off the others' (it stays in the record).`, "busy");
  } else if (p.kind === "done") {
    run = null;
    const [x, y, z] = p.pen_tip_mm;
    note("autotouch", `${p.touches} touches in ${fmt(p.elapsed_s, 0)} s (${fmt(p.per_touch_s, 1)} s per touch after finding the screen); ` +
      `${p.missed} descents met nothing, ${p.dropped} left out. Pen tip from the contacts: x ${fmt(x)} y ${fmt(y)} z ${fmt(z)} mm, contacts agree to ${fmt(p.rms_mm, 3)} mm RMS.`, "ok");
    refresh();
  } else if (p.kind === "stopped") {
    run = null;
    note("autotouch", `Stopped: ${p.reason}. The touches recorded so far are kept.`, "bad");
    refresh();
  }
  showProgress();
  refreshDisabled();
});

action("auto-btn", "autotouch", async () => {
  const pen = $("auto-pen").value.trim(), n = $("auto-n").value.trim();
  const body = { touches: Number(n), hover: $("auto-hover").checked };
  if (n === "" || !Number.isInteger(body.touches) || body.touches < 1 || body.touches > 200) {
    throw new Error(`touches must be a whole number from 1 to 200, not "${n}"`);
  }
  if (pen !== "") {
    body.pen_length_mm = Number(pen);
    if (!Number.isFinite(body.pen_length_mm) || body.pen_length_mm < 10 || body.pen_length_mm > 600) {
      throw new Error(`pen length must be 10 to 600 mm, not "${pen}"`);
    }
  }
  const r = await api("POST", `${base()}/autotouch`, body);
  run = { done: 0, of: r.planned, eta_s: null };
  note("autotouch", `Collecting ${r.planned} touches (run ${r.run}): finding the screen first…`, "busy");
  draw();
  showProgress();
});
