// Step 2, the capture: capture at the capture pose (the overlay of the
// session's current capture, or nothing), "Go to capture pose", which
// brings the arm back there (guarded, slow) after a jog or a check, and
// "Check the camera": one frame judged in words, with its overlay, before
// anything is kept.

import { $, action, api, base, esc, fmt, note, onDisabled, onView, refresh, say, state, url } from "./api.js";

let cameraChecks = 0;

action("camera-check-btn", "capture", async () => {
  note("capture", "Checking the camera (one frame, nothing kept)…", "busy");
  const r = await api("POST", "/api/camera-check");
  const lines = r.lines.filter((l) => !l.startsWith("verdict:"));
  $("camera-check-lines").innerHTML = lines.map((l) => `<li>${esc(l.trim())}</li>`).join("");
  const verdict = $("camera-check-verdict");
  verdict.textContent = r.verdict.replace(/^verdict: /, "Camera check: ");
  verdict.className = r.check.ready ? "ok" : "bad";
  const u = url("/api/camera-check/overlay.png");
  $("camera-check-overlay").src = `${u}${u.includes("?") ? "&" : "?"}n=${++cameraChecks}`;
  $("camera-check").hidden = false;
  // The verdict is right below, in its colour: the status line has nothing to add.
  note("capture", "");
});

onDisabled(() => {
  const s = state.status;
  $("camera-check-btn").disabled = !(s && s.camera) || !!(s && s.job);
});

onView((v) => {
  const overlay = $("capture-overlay");
  const result = $("capture-result");
  const last = v && v.captures[v.captures.length - 1];
  if (!last) {
    overlay.hidden = true;
    $("capture-overlay-key").hidden = true;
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
  $("capture-overlay-key").hidden = false;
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
