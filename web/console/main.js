// The operator console's entry point (plain ES modules, no build step): each
// section of the page is one module that renders only its own part from the
// open session's view (api.js); this file loads them in page order, connects
// to the daemon and opens the latest session. A new section is one module
// and one import here.

import { api, say } from "./api.js";
import { connect, showStatus } from "./header.js";
import { loadSessions } from "./sessions.js";
import "./steps.js";
import "./capture.js";
import "./record.js";
import "./autotouch.js";
import "./calibrate.js";
import "./check.js";
import "./pen.js";
import "./drift.js";
import "./export.js";

async function start() {
  try {
    showStatus(await api("GET", "/api/console/status"));
    await loadSessions();
  } catch (e) { say(e.message); }
}

// A restarted daemon may hold other sessions and other devices: read both again.
connect(start);
start();
