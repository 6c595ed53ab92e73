// Step 1, the session: the list, a new session, opening one. Opening a
// session re-renders every section from that session's view alone.

import { $, action, api, openSession, say, state } from "./api.js";

/// Re-reads the session list and opens `select` (else the open session if it
/// still exists, else the latest, else none).
export async function loadSessions(select) {
  const list = await api("GET", "/api/sessions");
  const sel = $("session-list");
  sel.innerHTML = "";
  for (const s of list) {
    const o = document.createElement("option");
    o.value = s.id;
    o.textContent = s.id + (s.label ? " – " + s.label : "");
    sel.appendChild(o);
  }
  const ids = list.map((s) => s.id);
  const keep = ids.includes(state.session) ? state.session : null;
  const pick = select || keep || (ids.length ? ids[ids.length - 1] : null);
  if (pick) sel.value = pick;
  $("session-none").hidden = ids.length > 0;
  await openSession(pick);
}

action("session-new", "sessions", async () => {
  const s = await api("POST", "/api/sessions", { label: $("session-label").value || null });
  await loadSessions(s.id);
  say(`Session ${s.id} created: capture next.`, true);
});

$("session-list").addEventListener("change", async (e) => {
  try { await openSession(e.target.value); } catch (err) { say(err.message); }
});

