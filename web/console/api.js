// What every console section shares: the daemon's REST API (same origin,
// the token in the query in LAN mode), the open session and its view, the
// banner, and two small buses: views (a section re-renders its own part from
// the open session's view, or clears it when there is none) and events
// (/ws/console). Sections import this module and never each other.

export const Q = window.TABLETCAL_QUERY || "";
export const $ = (id) => document.getElementById(id);
/// `quality`: the quality view of the open session's latest fit (once
/// read); `fitting`: a fit this page started runs; `checking`: the check
/// this page started runs, `{ done, total, left_s }` trials.
export const state = {
  session: null, view: null, status: null, active: null, connected: false,
  quality: null, fitting: false, checking: null,
};

/// This page's number, named in the fits it asks for: the daemon's status
/// and job events carry it back, so the page knows its own fit even when
/// the fit's events arrive after its answer (random, below 2⁵³; not
/// crypto.randomUUID, which plain-HTTP LAN pages lack).
export const CONSOLE_ID = (() => {
  const w = crypto.getRandomValues(new Uint32Array(2));
  return (w[0] & 0x1fffff) * 2 ** 32 + w[1];
})();

export function url(path) { return path + Q; }

export function fmt(v, d = 2) {
  if (v === null || v === undefined) return "–";
  const s = Number(v).toFixed(d);
  // No "−0.00": a zero is a zero.
  return Number(s) === 0 ? (0).toFixed(d) : s;
}

export function esc(s) {
  return String(s).replace(/[&<>"]/g, (c) => ({ "&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;" }[c]));
}

/// The banner under the header (sticky): `info` true for good news.
export function say(text, info) {
  const m = $("message");
  m.textContent = text;
  m.className = info ? "info" : "";
  m.hidden = !text;
}

/// A section's own status line (where the operator looks when they press
/// its button): `kind` "bad", "busy" or "ok".
export function note(section, text, kind) {
  const el = document.querySelector(`#${section} .note`);
  if (!el) return;
  el.textContent = text || "";
  el.className = "note" + (kind ? " " + kind : "");
  el.hidden = !text;
}

export async function api(method, path, body) {
  const res = await send(method, path, body);
  const text = await res.text();
  let data = null;
  try { data = text ? JSON.parse(text) : null; } catch (_) { data = text; }
  if (!res.ok) {
    const why = data && data.error ? data.error : (typeof data === "string" && data) || res.statusText;
    throw new Error(why);
  }
  return data;
}

/// The words every failure to reach the daemon starts with (the header
/// clears such a message when the connection is back).
export const UNREACHABLE = "Cannot reach the daemon";

/// One request; a GET that fails on the network (a connection dropped
/// under it: a daemon restarting, a kept-alive socket closed as it was
/// reused) is tried twice more, a quarter of a second apart. Anything else
/// may have acted already, so it is never repeated.
async function send(method, path, body) {
  for (let attempt = 1; ; attempt++) {
    try {
      return await fetch(url(path), {
        method,
        headers: body === undefined ? {} : { "Content-Type": "application/json" },
        body: body === undefined ? undefined : JSON.stringify(body),
      });
    } catch (e) {
      if (method !== "GET" || attempt === 3) {
        throw new Error(`${UNREACHABLE} (${method} ${path}): ${e.message}; is it running?`);
      }
      await new Promise((r) => setTimeout(r, 250));
    }
  }
}

/// The open session's API base, or a refusal in words when none is open.
export function base() {
  if (!state.session) throw new Error("no session is open: create one in step 1 (New session) or pick one from the list");
  return `/api/sessions/${state.session}`;
}

/// Wires `button` (an element or its id) to `fn`: the button is disabled
/// while `fn` runs (a double click runs it once), a refusal goes to the
/// banner and to `section`'s status line.
export function action(button, section, fn) {
  const b = typeof button === "string" ? $(button) : button;
  b.addEventListener("click", async () => {
    if (b.disabled) return;
    b.disabled = true;
    say("");
    note(section, "");
    try { await fn(); } catch (e) {
      say(e.message);
      note(section, e.message, "bad");
    } finally { b.disabled = false; refreshDisabled(); }
  });
}

const views = [];
const disablers = [];
const handlers = new Map();

/// `render(view)` runs whenever the open session's view changes (`null`:
/// no session open); each section renders only its own part.
export function onView(render) { views.push(render); }

/// `update()` runs after every view and every action: a section disables
/// what cannot run yet.
export function onDisabled(update) { disablers.push(update); }

export function refreshDisabled() { for (const f of disablers) f(); }

/// `fn(event)` runs for every console event of `type`.
export function on(type, fn) {
  if (!handlers.has(type)) handlers.set(type, []);
  handlers.get(type).push(fn);
}

export function emit(e) { for (const fn of handlers.get(e.type) || []) fn(e); }

/// The latest calibration of view `v`, of either model (they share their
/// numbers): `{ n, three_d, rec }`, or null when there is none.
export function latestCalibration(v) {
  if (!v) return null;
  const last = (list) => (list && list.length ? list[list.length - 1] : null);
  const p = last(v.calibrations), t = last(v.calibrations_3d);
  if (t && (!p || t.n > p.n)) return { n: t.n, three_d: true, rec: t };
  return p ? { n: p.n, three_d: false, rec: p } : null;
}

/// Re-reads the open session's view and re-renders every section.
export async function refresh() {
  state.view = state.session ? await api("GET", `/api/sessions/${state.session}`) : null;
  for (const render of views) render(state.view);
  refreshDisabled();
}

/// Opens session `id` (`null`: none).
export async function openSession(id) {
  if (id !== state.session) { state.active = null; state.quality = null; }
  state.session = id;
  await refresh();
}
