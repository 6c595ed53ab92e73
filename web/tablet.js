// tabletcal tablet page: draws the landmarks the daemon asks for, exactly one
// CSS px (s×s device px) or one device px each, on a canvas sized in device px,
// and reports every pen contact in fractional CSS px. The daemon, not this page,
// computes the Δ against the landmark; the page only shows it. While the camera
// captures, the daemon switches the show's pattern (the blank page, every
// landmark, coded groups); the page says "shown" once each is on screen. An
// active pen hovering in range (no button, pressure 0) is reported as "hover",
// at most once per animation frame, and once more without a point when it
// leaves the range: the robot's automatic touches slow down on it.
//
// Protocol: protocol::tablet in the Rust workspace; golden examples of every
// message in fixtures/tablet/. Plain script, no build step.
"use strict";
(() => {
  const PROTOCOL = 3;
  const PAGE_VERSION = document.documentElement.dataset.version || "dev";
  const LIGHT = "#c8c8c8"; // marks and text: never dark, never a landmark to the camera
  const DARK = "#000";

  const canvas = document.getElementById("landmarks");
  const statusBox = document.getElementById("status");
  const ctx = canvas.getContext("2d", { alpha: false });

  let show = null;       // the latest "show" from the daemon
  let lastDelta = null;  // the latest Δ the daemon computed
  let socket = null;
  let seq = 0;
  let backoff = 500;     // ms, doubled up to 8 s while the daemon is away
  let dpr = window.devicePixelRatio || 1;
  let painting = false;  // a "shown" report is waiting for its animation frames

  // ---- drawing ----------------------------------------------------------------

  function resize() {
    dpr = window.devicePixelRatio || 1;
    const w = window.innerWidth, h = window.innerHeight;
    canvas.style.width = w + "px";
    canvas.style.height = h + "px";
    canvas.width = Math.round(w * dpr);
    canvas.height = Math.round(h * dpr);
    draw();
  }

  // The square of n device px whose centre is the landmark's CSS position
  // (x, y); an odd n starts at round(s·x − n/2).
  function square(x, y, n) {
    return [Math.round(x * dpr - n / 2), Math.round(y * dpr - n / 2), n];
  }

  // Whether the pattern draws landmark `id`: "all", "blank" or {only: [ids]}.
  function drawn(pattern, id) {
    if (!pattern || pattern.draw === "all") return true;
    if (pattern.draw === "blank") return false;
    return Array.isArray(pattern.draw.only) && pattern.draw.only.includes(id);
  }

  // Tells the daemon which pattern is on screen. A requestAnimationFrame
  // callback runs before the frame it belongs to is painted: what was drawn by
  // then is on screen once the next callback runs. Patterns that come faster
  // than frames are reported as the latest one painted.
  function reportShown() {
    if (painting) return;
    painting = true;
    requestAnimationFrame(() => {
      const seq = show && show.pattern ? show.pattern.seq : null;
      requestAnimationFrame(() => {
        painting = false;
        if (seq === null) return;
        if (send({ type: "shown", seq, painted_at_ms: performance.timeOrigin + performance.now() })) {
          document.documentElement.dataset.shown = String(seq);
        }
        if (show && show.pattern && show.pattern.seq !== seq) reportShown();
      });
    });
  }

  function draw() {
    // What is on screen, for people debugging and for the browser test, which
    // waits on it instead of sleeping.
    const root = document.documentElement.dataset;
    root.phase = show ? show.phase : "none";
    root.canvas = canvas.width + "x" + canvas.height;
    root.pattern = show && show.pattern ? String(show.pattern.seq) : "none";
    ctx.setTransform(1, 0, 0, 1, 0, 0); // device px, no scaling
    ctx.imageSmoothingEnabled = false;
    ctx.fillStyle = "#fff";
    ctx.fillRect(0, 0, canvas.width, canvas.height);
    if (!show) return;
    const n = show.landmark_size === "device_pixel" ? 1 : Math.max(1, Math.round(dpr));
    ctx.fillStyle = DARK;
    for (const l of show.layout.landmarks) {
      if (!drawn(show.pattern, l.id)) continue;
      const [sx, sy, size] = square(l.x, l.y, n);
      ctx.fillRect(sx, sy, size, size);
    }
    if (show.phase === "capture") return; // the camera looks: landmarks only
    const active = show.layout.landmarks.find((l) => l.id === show.active_landmark);
    ctx.strokeStyle = LIGHT;
    ctx.lineWidth = Math.max(1, Math.round(dpr));
    if (active && show.phase === "touch") {
      // A light ring well clear of the landmark: visible to the operator,
      // irrelevant to the pen and the digitiser.
      ctx.beginPath();
      ctx.arc(active.x * dpr, active.y * dpr, 24 * dpr, 0, 2 * Math.PI);
      ctx.stroke();
    }
    if (lastDelta) {
      const d = lastDelta;
      ctx.fillStyle = LIGHT;
      ctx.font = Math.round(16 * dpr) + "px system-ui, sans-serif";
      const text = "landmark " + d.landmark_id + ": Δx " + d.dx.toFixed(2) + " px (" +
        d.dx_mm.toFixed(3) + " mm), Δy " + d.dy.toFixed(2) + " px (" + d.dy_mm.toFixed(3) + " mm)";
      ctx.fillText(text, 12 * dpr, canvas.height - 12 * dpr);
    }
  }

  function setStatus(text) {
    statusBox.hidden = !text;
    statusBox.textContent = text || "";
  }

  // ---- connection -------------------------------------------------------------

  function wsUrl() {
    const proto = location.protocol === "https:" ? "wss:" : "ws:";
    const token = new URLSearchParams(location.search).get("token");
    return proto + "//" + location.host + "/ws/tablet" + (token ? "?token=" + encodeURIComponent(token) : "");
  }

  function hello() {
    return {
      type: "hello",
      protocol: PROTOCOL,
      page_version: PAGE_VERSION,
      device_pixel_ratio: window.devicePixelRatio || 1,
      viewport: { width: window.innerWidth, height: window.innerHeight },
      screen: { width: window.screen.width, height: window.screen.height },
      user_agent: navigator.userAgent,
    };
  }

  function send(msg) {
    if (socket && socket.readyState === WebSocket.OPEN) {
      socket.send(JSON.stringify(msg));
      return true;
    }
    return false;
  }

  function connect() {
    setStatus(socket ? "reconnecting…" : "connecting…");
    const ws = new WebSocket(wsUrl());
    socket = ws;
    ws.onopen = () => send(hello());
    ws.onmessage = (event) => {
      let msg;
      try { msg = JSON.parse(event.data); } catch (e) { return; }
      switch (msg.type) {
        case "welcome":
          backoff = 500;
          setStatus("");
          break;
        case "show":
          show = msg;
          draw();
          reportShown();
          break;
        case "ack":
          if (msg.delta) { lastDelta = msg.delta; draw(); }
          break;
        case "error":
          console.warn("tabletcal daemon:", msg.code, msg.message);
          if (msg.code !== "input_ignored") setStatus(msg.message);
          break;
      }
    };
    ws.onclose = (event) => {
      if (socket !== ws) return;
      setStatus("daemon unreachable" + (event.reason ? ": " + event.reason : "") + "; retrying");
      setTimeout(connect, backoff);
      backoff = Math.min(backoff * 2, 8000);
    };
  }

  // ---- input ------------------------------------------------------------------

  function accepted(pointerType) {
    const input = show ? show.input : { pen: true, touch: false, mouse: false };
    return (pointerType === "pen" && input.pen) ||
      (pointerType === "touch" && input.touch) ||
      (pointerType === "mouse" && input.mouse);
  }

  function point(e) {
    return {
      x: e.clientX,
      y: e.clientY,
      pressure: e.pressure,
      timestamp_ms: performance.timeOrigin + e.timeStamp,
    };
  }

  canvas.addEventListener("pointerdown", (e) => {
    e.preventDefault();
    if (!accepted(e.pointerType)) return; // palms and stray clicks never count
    hovering = false;
    hoverPoint = null;
    const coalesced = typeof e.getCoalescedEvents === "function" ? e.getCoalescedEvents().map(point) : [];
    seq += 1;
    send({ type: "contact", seq, pointer_type: e.pointerType, point: point(e), coalesced });
    document.documentElement.dataset.sent = String(seq);
  });

  // Hover: the latest position waits for the next animation frame, so a
  // 240 Hz pen sends no more than the screen's frame rate.
  let hoverPoint = null;
  let hoverType = null;
  let hoverQueued = false;
  let hovering = false;
  function flushHover() {
    hoverQueued = false;
    if (hoverPoint === null) return;
    send({ type: "hover", pointer_type: hoverType, point: hoverPoint });
    hoverPoint = null;
  }
  function hovered(e) {
    if (!accepted(e.pointerType) || e.buttons !== 0 || e.pressure > 0) return;
    hoverType = e.pointerType;
    hoverPoint = { x: e.clientX, y: e.clientY, pressure: 0, timestamp_ms: performance.timeOrigin + e.timeStamp };
    hovering = true;
    if (!hoverQueued) {
      hoverQueued = true;
      requestAnimationFrame(flushHover);
    }
  }
  function leftRange(e) {
    if (!hovering || !accepted(e.pointerType)) return;
    hovering = false;
    hoverPoint = null;
    send({ type: "hover", pointer_type: e.pointerType, point: null });
  }
  canvas.addEventListener("pointermove", hovered);
  canvas.addEventListener("pointerover", hovered);
  for (const type of ["pointerleave", "pointercancel"]) canvas.addEventListener(type, leftRange);

  for (const type of ["contextmenu", "selectstart", "dragstart", "gesturestart", "dblclick"]) {
    document.addEventListener(type, (e) => e.preventDefault());
  }
  document.addEventListener("touchmove", (e) => e.preventDefault(), { passive: false });

  // ---- screen -----------------------------------------------------------------

  let wakeLock = null;
  async function keepAwake() {
    if (!("wakeLock" in navigator) || document.visibilityState !== "visible") return;
    try { wakeLock = await navigator.wakeLock.request("screen"); } catch (e) { wakeLock = null; }
  }
  document.addEventListener("visibilitychange", keepAwake);

  // A DPR change (window moved to another screen, scaling changed) does not
  // always fire "resize": watch the resolution media query too.
  function watchRatio() {
    const mq = window.matchMedia("(resolution: " + (window.devicePixelRatio || 1) + "dppx)");
    mq.addEventListener("change", () => { resize(); send(hello()); watchRatio(); }, { once: true });
  }
  window.addEventListener("resize", () => { resize(); send(hello()); });

  resize();
  watchRatio();
  keepAwake();
  connect();
})();
