// Step 3, the record step: the landmark table of the open session, the
// landmark being recorded (its yaw), the live Δ of the last touch, the
// simulated jog and Record (once per contact, however often it is clicked).

import { $, action, api, base, fmt, note, on, onDisabled, onView, refresh, say, state } from "./api.js";

function showActive() {
  const a = state.active;
  $("active").textContent = a
    ? `Landmark ${a.id} (m = ${a.index}): jog the pen onto it with hand yaw φ = ${fmt(a.phi_deg, 1)}° (DENSO RZ = ${fmt(a.rz_deg, 1)}°).`
    : "No landmark selected.";
  $("touch").textContent = "Last touch: none";
  refreshDisabledRecord();
}

function refreshDisabledRecord() { $("record-btn").disabled = !state.active || !state.session; }

onDisabled(refreshDisabledRecord);

onView((v) => {
  const tb = $("landmarks").querySelector("tbody");
  tb.innerHTML = "";
  if (!v) { showActive(); return; }
  for (const row of v.landmarks) {
    const tr = document.createElement("tr");
    if (state.active && state.active.id === row.id) tr.className = "active";
    const t = v.touches.find((x) => x.landmark_id === row.id);
    tr.innerHTML = `<td>${row.active.index}</td><td>${row.id}</td><td>${fmt(row.x, 0)}, ${fmt(row.y, 0)}</td>` +
      `<td>${fmt(row.active.phi_deg, 1)}° (RZ ${fmt(row.active.rz_deg, 1)}°)</td>` +
      `<td>${t ? `Δ (${fmt(t.delta.dx, 1)}, ${fmt(t.delta.dy, 1)}) px` : "–"}</td><td></td>`;
    const b = document.createElement("button");
    b.textContent = t ? "Redo" : "Select";
    action(b, "record", async () => {
      state.active = await api("POST", `${base()}/landmark`, { landmark_id: row.id });
      showActive();
      await refresh();
    });
    tr.lastChild.appendChild(b);
    tb.appendChild(tr);
  }
  const n = v.touches.length;
  $("record-count").textContent = `${n} of ${v.landmarks.length} landmarks recorded.`;
});

on("touch", (e) => {
  const d = e.touch.delta;
  $("touch").textContent = d
    ? `Last touch: Δ = (${fmt(d.dx, 1)}, ${fmt(d.dy, 1)}) px = (${fmt(d.dx_mm, 2)}, ${fmt(d.dy_mm, 2)}) mm from landmark ${d.landmark_id}`
    : `Last touch at (${fmt(e.touch.contact.x, 1)}, ${fmt(e.touch.contact.y, 1)}) px (no landmark selected)`;
});

on("landmark", (e) => {
  if (e.session !== state.session) return;
  state.active = e.landmark;
  showActive();
});

on("recorded", (e) => { if (e.session === state.session) refresh(); });
on("captured", (e) => { if (e.session === state.session) refresh(); });

action("record-btn", "record", async () => {
  if (!state.active) throw new Error("select a landmark first (its row's Select button)");
  const t = await api("POST", `${base()}/record`, { landmark_id: state.active.id });
  const text = `Recorded landmark ${t.landmark_id} (sample ${t.n}).`;
  say(text, true);
  note("record", text, "ok");
  await refresh();
});

action("jog-btn", "record", async () => {
  if (!state.active) throw new Error("select a landmark first (its row's Select button)");
  await api("POST", `${base()}/jog`, { landmark_id: state.active.id });
});
