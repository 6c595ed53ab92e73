// The header: the devices, the live hand pose, STOP, the tablet link; and the
// connection to the daemon (/ws/console). While the daemon is unreachable
// every device shows red; when it is back the open sections refresh by
// themselves.

import { $, UNREACHABLE, api, emit, fmt, on, refreshDisabled, say, state } from "./api.js";

function set(id, text, ok) {
  const el = $(id);
  el.textContent = text;
  el.className = ok ? "ok" : "bad";
}

export function showStatus(s) {
  state.status = s;
  const robot = s.robot_connected
    ? "robot: connected"
    : s.robot_configured
      ? "robot: not answering"
      : "robot: not connected";
  set("dev-robot", robot, s.robot_connected);
  set("dev-camera", s.camera ? "camera: " + s.camera : "camera: not connected", !!s.camera);
  set("dev-tablet", s.tablets ? `tablet: ${s.tablets} connected` : "tablet: not connected", s.tablets > 0);
  showPose(s.hand_pose, s.robot_error);
  for (const b of document.querySelectorAll(".sim-only")) b.hidden = !s.simulated_operator;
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
    el.textContent = `hand: x ${fmt(p.x)} y ${fmt(p.y)} z ${fmt(p.z)} mm · rx ${fmt(p.rx, 1)} ry ${fmt(p.ry, 1)} rz ${fmt(p.rz, 1)}°`;
    el.className = "ok";
  } else {
    el.textContent = err ? "hand: " + err : "hand: –";
    el.className = err ? "bad" : "";
  }
}

function showDisconnected() {
  set("dev-robot", "robot: unknown (daemon unreachable)", false);
  set("dev-camera", "camera: unknown", false);
  set("dev-tablet", "tablet: unknown", false);
  set("dev-pose", "hand: –", false);
  document.body.dataset.daemon = "down";
}

on("hello", (e) => showStatus(e.status));
on("lagged", (e) => showStatus(e.status));
on("pose", (e) => showPose(e.pose, e.error));
// The daemon's one long job, whichever console started it.
on("job", (e) => {
  if (state.status) {
    state.status.job = e.job;
    state.status.job_console = e.console;
  }
  refreshDisabled();
});
on("error", (e) => say(e.message));

/// Connects to /ws/console; `onReconnect()` runs when the connection comes
/// back after a loss (a restarted daemon: its sessions may differ).
export function connect(onReconnect) {
  const proto = location.protocol === "https:" ? "wss:" : "ws:";
  let lost = false;
  const open = () => {
    const ws = new WebSocket(`${proto}//${location.host}/ws/console${window.TABLETCAL_QUERY || ""}`);
    ws.onmessage = (m) => emit(JSON.parse(m.data));
    ws.onopen = () => {
      state.connected = true;
      document.body.dataset.daemon = "up";
      if (lost) {
        lost = false;
        const m = $("message").textContent;
        if (m.startsWith("Lost") || m.startsWith(UNREACHABLE)) say("");
        onReconnect();
      }
    };
    ws.onclose = () => {
      state.connected = false;
      if (!lost) say("Lost the connection to the daemon; reconnecting…");
      lost = true;
      showDisconnected();
      setTimeout(open, 1000);
    };
  };
  open();
}

$("stop").addEventListener("click", async () => {
  try { await api("POST", "/api/stop"); say("Halted."); } catch (e) { say(e.message); }
});
