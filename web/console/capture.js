// Step 2, the capture: capture at the capture pose (the overlay of the
// session's current capture, or nothing), and "Go to capture pose", which
// brings the arm back there (guarded, slow) after a jog or a check.

import { $, action, api, base, esc, fmt, note, onView, refresh, say, url } from "./api.js";

onView((v) => {
  const overlay = $("capture-overlay");
  const result = $("capture-result");
  const last = v && v.captures[v.captures.length - 1];
  if (!last) {
    overlay.hidden = true;
    overlay.removeAttribute("src");
    result.textContent = v ? "No capture yet in this session." : "";
    return;
  }
  const p = last.capture_pose;
  let html = `Capture ${last.n}: ${last.landmarks.length} landmarks found at (${fmt(p.x)}, ${fmt(p.y)}, ${fmt(p.z)}) mm.`;
  if (last.problems.length) {
    html += `<ul class="problems">${last.problems.map((x) => `<li>${esc(x)}</li>`).join("")}</ul>`;
    const cur = v.captures.find((c) => c.n === v.current_capture);
    html += cur
      ? `<p>Capture ${cur.n} stays the one used. Go to the capture pose, then capture again.</p>`
      : "<p>Not usable: go to the capture pose (or put the arm where the camera sees the whole tablet), then capture again.</p>";
  }
  result.innerHTML = html;
  // The overlay is the latest capture's, so a rejected capture's is what is seen.
  overlay.src = url(`${base()}/captures/${last.n}/overlay.png`);
  overlay.hidden = false;
});

action("capture-btn", "capture", async () => {
  note("capture", "Capturing…", "busy");
  const c = await api("POST", `${base()}/capture`);
  const good = !c.problems.length;
  // The problems themselves are listed under the capture; here, what to do.
  const text = good
    ? `Capture ${c.n}: every landmark found.`
    : `Capture kept, but: ${c.problems.length} problem${c.problems.length > 1 ? "s" : ""} (listed below). Go to the capture pose, then capture again.`;
  say(text, good);
  note("capture", text, good ? "ok" : "bad");
  await refresh();
});

action("capture-pose-btn", "capture", async () => {
  note("capture", "Going to the capture pose (slowly; STOP halts the arm)…", "busy");
  const p = await api("POST", `${base()}/capture-pose`);
  const text = `At the capture pose (${fmt(p.x)}, ${fmt(p.y)}, ${fmt(p.z)}) mm: capture again.`;
  say(text, true);
  note("capture", text, "ok");
});
