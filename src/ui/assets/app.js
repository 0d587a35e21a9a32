// fisheye-mocap live view: reads /ws (room, state, thumbnails) and draws. No library, no
// network beyond this server. window.__ui counts what was received and drawn (for tests).
"use strict";
(function () {
  const ui = (window.__ui = { states: 0, rooms: 0, thumbs: {}, draws3d: 0, latencies: [], errors: [] });
  window.addEventListener("error", (e) => ui.errors.push(String(e.message)));
  const token = new URLSearchParams(location.search).get("token");
  const wsUrl = (location.protocol === "https:" ? "wss://" : "ws://") + location.host + "/ws" + (token ? "?token=" + encodeURIComponent(token) : "");
  let room = null, state = null;
  const cams = []; // per camera: {card, canvas, ctx, stats, image, seq}
  const view = { yaw: -0.7, pitch: 0.45, dist: 7.0 };
  const $ = (id) => document.getElementById(id);
  const fmt = (v, d = 1) => (v === null || v === undefined || !isFinite(v) ? "-" : v.toFixed(d));

  function camCard(i, c) {
    const card = document.createElement("div");
    card.className = "cam";
    card.innerHTML = '<div class="name"></div><canvas width="240" height="240"></canvas><div class="stats"></div>';
    card.querySelector(".name").textContent = c.name;
    $("cameras").appendChild(card);
    const canvas = card.querySelector("canvas");
    return { card, canvas, ctx: canvas.getContext("2d"), stats: card.querySelector(".stats"), image: null, factor: 1, seq: 0 };
  }

  function drawCamera(i) {
    const c = cams[i], s = state && state.cameras[i];
    if (!c || !s) return;
    const ctx = c.ctx;
    if (c.image) {
      if (c.canvas.width !== c.image.width || c.canvas.height !== c.image.height) {
        c.canvas.width = c.image.width; c.canvas.height = c.image.height;
      }
      ctx.putImageData(c.image, 0, 0);
    } else {
      ctx.fillStyle = "#000"; ctx.fillRect(0, 0, c.canvas.width, c.canvas.height);
    }
    const k = c.image ? c.canvas.width / s.width : c.canvas.width / s.width;
    const px = (u) => (u + 0.5) * k;
    ctx.lineWidth = 1;
    if (s.window) {
      ctx.strokeStyle = "#db5"; ctx.strokeRect(s.window[0] * k, s.window[1] * k, s.window[2] * k, s.window[3] * k);
    }
    ctx.strokeStyle = "#fa3";
    for (const st of s.statics) { ctx.beginPath(); ctx.arc(px(st[0]), px(st[1]), Math.max(3, st[2] * k), 0, 7); ctx.stroke(); }
    ctx.strokeStyle = "#5af";
    for (const b of s.blobs) { ctx.beginPath(); ctx.arc(px(b[0]), px(b[1]), 5, 0, 7); ctx.stroke(); }
    if (s.tracked_at) { ctx.strokeStyle = "#6e6"; ctx.beginPath(); ctx.arc(px(s.tracked_at[0]), px(s.tracked_at[1]), 8, 0, 7); ctx.stroke(); }
    if (s.reprojection) {
      const [u, v] = [px(s.reprojection[0]), px(s.reprojection[1])];
      ctx.strokeStyle = "#e5e"; ctx.beginPath(); ctx.moveTo(u - 7, v); ctx.lineTo(u + 7, v); ctx.moveTo(u, v - 7); ctx.lineTo(u, v + 7); ctx.stroke();
    }
    if (!textDue) return;
    const cls = s.tracking === "tracked" ? "ok" : s.tracking === "lost" ? "bad" : "warn";
    c.stats.innerHTML = `<span class="${cls}">${s.tracking.replace("_", " ")}</span> &middot; ${fmt(s.fps, 1)} fps &middot; detect ${fmt(s.detect_ms, 3)} ms<br>`;
    c.stats.appendChild(document.createTextNode(s.why || "\u00a0"));
  }

  // Projections of the room views. 3D: a camera orbiting the room's centre.
  function centre() {
    if (!room || !room.cameras.length) return [0, 0, 1];
    const pts = room.cameras.map((c) => c.centre).concat(room.pattern);
    const m = [0, 1, 2].map((k) => pts.reduce((a, p) => a + p[k], 0) / pts.length);
    m[2] = Math.max(0.5, m[2] * 0.5);
    return m;
  }
  function project3d(canvas, c0) {
    // Turn the room about Z by yaw, then look along the turned +y, tilted down by pitch, from
    // view.dist behind the room's centre.
    const cy = Math.cos(view.yaw), sy = Math.sin(view.yaw), cp = Math.cos(view.pitch), sp = Math.sin(view.pitch);
    const f = canvas.height * 1.2;
    return (p) => {
      const x = p[0] - c0[0], y = p[1] - c0[1], z = p[2] - c0[2];
      const xr = cy * x + sy * y, yr = -sy * x + cy * y;
      const depth = view.dist + cp * yr - sp * z;
      const up = sp * yr + cp * z;
      if (depth < 0.1) return null;
      return [canvas.width / 2 + (f * xr) / depth, canvas.height / 2 - (f * up) / depth];
    };
  }
  function projectPlane(canvas, a, b) {
    // Fit the room box (cameras, pattern) into the canvas, axes a (right) and b (up).
    let lo = [-1, -1], hi = [4, 4];
    if (room && room.cameras.length) {
      // The room alone sets the scale (so that the static layer holds): cameras, pattern and
      // the covered volume, whose margin holds the flights.
      const pts = room.cameras.map((c) => c.centre).concat(room.pattern, room.covered);
      lo = [Infinity, 0]; hi = [-Infinity, -Infinity];
      for (const p of pts) {
        lo[0] = Math.min(lo[0], p[a]); lo[1] = Math.min(lo[1], p[b]);
        hi[0] = Math.max(hi[0], p[a]); hi[1] = Math.max(hi[1], p[b]);
      }
    }
    const pad = 0.4, w = hi[0] - lo[0] + 2 * pad, h = hi[1] - lo[1] + 2 * pad;
    const s = Math.min(canvas.width / w, canvas.height / h);
    const ox = (canvas.width - s * w) / 2, oy = (canvas.height - s * h) / 2;
    return (p) => [ox + s * (p[a] - lo[0] + pad), canvas.height - oy - s * (p[b] - lo[1] + pad)];
  }

  function line(ctx, P, a, b) {
    const p = P(a), q = P(b);
    if (!p || !q) return;
    ctx.beginPath(); ctx.moveTo(p[0], p[1]); ctx.lineTo(q[0], q[1]); ctx.stroke();
  }
  function dot(ctx, P, a, r) {
    const p = P(a);
    if (!p) return;
    ctx.beginPath(); ctx.arc(p[0], p[1], r, 0, 7); ctx.fill();
  }
  const add = (p, d, s) => [p[0] + d[0] * s, p[1] + d[1] * s, p[2] + d[2] * s];

  // What does not move (the floor, the covered volume, the pattern, the cameras) is drawn once
  // per room and view into a layer of its own; each state only copies it and adds the rest.
  const layers = new Map();
  function drawRoom(canvas, P, is3d) {
    const key = [ui.rooms, is3d ? [view.yaw, view.pitch, view.dist].join() : ""].join("|");
    let layer = layers.get(canvas.id);
    if (!layer || layer.key !== key) {
      const c = document.createElement("canvas");
      c.width = canvas.width; c.height = canvas.height;
      drawStatic(c.getContext("2d"), c, P, is3d);
      layer = { key, canvas: c };
      layers.set(canvas.id, layer);
    }
    const ctx = canvas.getContext("2d");
    ctx.drawImage(layer.canvas, 0, 0);
    drawMoving(ctx, P);
  }
  function drawStatic(ctx, canvas, P, is3d) {
    ctx.fillStyle = "#151515"; ctx.fillRect(0, 0, canvas.width, canvas.height);
    if (is3d) {
      // The floor grid, 1 m.
      ctx.strokeStyle = "#2a2a2a"; ctx.lineWidth = 1;
      const c0 = centre();
      for (let i = -4; i <= 4; i++) {
        line(ctx, P, [c0[0] + i, c0[1] - 4, 0], [c0[0] + i, c0[1] + 4, 0]);
        line(ctx, P, [c0[0] - 4, c0[1] + i, 0], [c0[0] + 4, c0[1] + i, 0]);
      }
      ctx.strokeStyle = "#c44"; line(ctx, P, [0, 0, 0], [0.5, 0, 0]);
      ctx.strokeStyle = "#4c4"; line(ctx, P, [0, 0, 0], [0, 0.5, 0]);
      ctx.strokeStyle = "#48f"; line(ctx, P, [0, 0, 0], [0, 0, 0.5]);
    }
    if (room) {
      ctx.fillStyle = "rgba(60,170,100,0.22)";
      for (const c of room.covered) { const p = P(c); if (p) ctx.fillRect(p[0] - 0.75, p[1] - 0.75, 1.5, 1.5); }
      ctx.fillStyle = "#fa3";
      for (const p of room.pattern) dot(ctx, P, p, 3);
      for (const c of room.cameras) {
        ctx.strokeStyle = "#5af"; ctx.fillStyle = "#5af"; ctx.lineWidth = 1;
        dot(ctx, P, c.centre, 4);
        line(ctx, P, c.centre, add(c.centre, c.axis, 0.8));
        ctx.strokeStyle = "rgba(85,170,255,0.45)";
        const o = c.outline.map((d) => add(c.centre, d, 0.5));
        for (let i = 0; i < o.length; i++) { line(ctx, P, o[i], o[(i + 1) % o.length]); if (i % 8 === 0) line(ctx, P, c.centre, o[i]); }
        const p = P(c.centre);
        if (p) { ctx.fillStyle = "#9cf"; ctx.fillText(c.name, p[0] + 6, p[1] - 6); }
      }
    }
  }
  const VEHICLE_COLOURS = ["#6e6", "#f96", "#6cf", "#fd5", "#e7f", "#ccc"];
  function drawMoving(ctx, P) {
    if (state) {
      ctx.strokeStyle = "rgba(230,90,230,0.8)"; ctx.lineWidth = 1;
      for (const r of state.rays) line(ctx, P, r.origin, add(r.origin, r.dir, 8));
      ctx.strokeStyle = "#6e6"; ctx.lineWidth = 2;
      for (let i = 1; i < state.track.length; i++) line(ctx, P, state.track[i - 1], state.track[i]);
      const e = state.estimate;
      if (e) {
        ctx.fillStyle = "#6e6"; dot(ctx, P, e.position, 4);
        ctx.strokeStyle = "#bfb"; ctx.lineWidth = 1;
        // The ellipsoid's three principal sections, magnified 20 times to be visible.
        for (const [a, b] of [[0, 1], [1, 2], [0, 2]]) {
          const pts = [];
          for (let t = 0; t <= 24; t++) {
            const c = Math.cos((t / 24) * 2 * Math.PI) * 20, s = Math.sin((t / 24) * 2 * Math.PI) * 20;
            pts.push([0, 1, 2].map((k) => e.position[k] + e.axes[a][k] * c + e.axes[b][k] * s));
          }
          for (let t = 1; t < pts.length; t++) line(ctx, P, pts[t - 1], pts[t]);
        }
      }
      const ap = state.link && state.link.autopilot_position;
      if (ap) { ctx.strokeStyle = "#fff"; const p = P(ap); if (p) { ctx.strokeRect(p[0] - 4, p[1] - 4, 8, 8); } }
      // Several vehicles: each one's newest estimate, a dot of its own colour with its name.
      (state.vehicles || []).forEach((v, i) => {
        if (!v.estimate) return;
        ctx.fillStyle = VEHICLE_COLOURS[i % VEHICLE_COLOURS.length];
        dot(ctx, P, v.estimate.position, 4);
        const p = P(v.estimate.position);
        if (p) ctx.fillText(v.name, p[0] + 6, p[1] + 12);
      });
    }
  }

  // Text changes force a layout: at most every TEXT_PERIOD_MS (the canvases follow every state).
  const TEXT_PERIOD_MS = 240;
  let lastText = -1e9, textDue = true;
  function drawAll() {
    const t = performance.now();
    textDue = t - lastText >= TEXT_PERIOD_MS;
    if (textDue) lastText = t;
    if (state) {
      state.cameras.forEach((_, i) => drawCamera(i));
    }
    if (state && textDue) {
      const e = state.estimate;
      const vs = state.vehicles || [];
      $("estimate").textContent = vs.length
        ? vs.map((v) => {
          const x = v.estimate, l = v.link;
          const link = l ? `, sent ${l.sent}, withheld ${l.withheld + l.withheld_uncertain + l.withheld_future}, autopilot ${l.autopilot_up ? "up" : "down"}` : "";
          return x
            ? `${v.name} ${x.mode}: (${fmt(x.position[0], 3)}, ${fmt(x.position[1], 3)}, ${fmt(x.position[2], 3)}) m, sigma (${fmt(x.sigma[0] * 1e3, 2)}, ${fmt(x.sigma[1] * 1e3, 2)}, ${fmt(x.sigma[2] * 1e3, 2)}) mm, ${fmt(x.age_ms, 0)} ms old${link}`
            : `${v.name}: no estimate yet${link}`;
        }).join(" | ")
        : e
        ? `${e.mode}: ${e.mode === "light" ? "light" : "centre of gravity"} at (${fmt(e.position[0], 3)}, ${fmt(e.position[1], 3)}, ${fmt(e.position[2], 3)}) m, sigma (${fmt(e.sigma[0] * 1e3, 2)}, ${fmt(e.sigma[1] * 1e3, 2)}, ${fmt(e.sigma[2] * 1e3, 2)}) mm, ${e.cameras} cameras, resets ${e.reset_epoch}, ${fmt(e.age_ms, 0)} ms old`
        : "no estimate yet";
      const l = state.link;
      $("linkbox").innerHTML = !l ? "link: none (replay)" :
        `link: <span class="${l.autopilot_up ? "ok" : "bad"}">${l.autopilot_up ? "autopilot up" : l.connected ? "no heartbeat" : "not connected"}</span>` +
        ` &middot; heartbeat ${fmt(l.heartbeat_age_ms === null ? null : l.heartbeat_age_ms / 1e3, 1)} s ago &middot; sent ${l.sent}, withheld ${l.withheld + l.withheld_uncertain + l.withheld_future}, dropped ${l.dropped}` +
        ` &middot; latency p50 ${fmt(l.latency_p50_ms, 2)} / p99 ${fmt(l.latency_p99_ms, 2)} ms` +
        (l.autopilot_position ? ` &middot; autopilot at (${fmt(l.autopilot_position[0], 3)}, ${fmt(l.autopilot_position[1], 3)}, ${fmt(l.autopilot_position[2], 3)})` : "");
    }
    // The room views are redrawn at most every ROOM_PERIOD_MS, at once
    // on a new room or when the view is turned.
    const now = performance.now();
    if (roomDirty || now - lastRoomDraw >= ROOM_PERIOD_MS) {
      roomDirty = false;
      lastRoomDraw = now;
      const v3 = $("view3d");
      drawRoom(v3, project3d(v3, centre()), true);
      ui.draws3d++;
      const top = $("top"), side = $("side");
      drawRoom(top, projectPlane(top, 0, 1), false);
      drawRoom(side, projectPlane(side, 0, 2), false);
    }
  }
  const ROOM_PERIOD_MS = 95;
  let lastRoomDraw = -1e9, roomDirty = true;

  let pending = false;
  function schedule() {
    if (pending) return;
    pending = true;
    requestAnimationFrame(() => { pending = false; drawAll(); });
  }

  function onThumbnail(buf) {
    const d = new DataView(buf);
    if (d.getUint8(0) !== 1) return;
    const i = d.getUint8(1), w = d.getUint16(2, true), h = d.getUint16(4, true);
    const seq = Number(d.getBigUint64(8, true));
    const c = cams[i];
    if (!c || w * h + 16 > buf.byteLength) return;
    const px = new Uint8Array(buf, 16, w * h);
    const img = new ImageData(w, h);
    for (let k = 0; k < w * h; k++) { const v = px[k]; img.data[4 * k] = v; img.data[4 * k + 1] = v; img.data[4 * k + 2] = v; img.data[4 * k + 3] = 255; }
    c.image = img; c.seq = seq;
    ui.thumbs[i] = (ui.thumbs[i] || 0) + 1;
    schedule();
  }

  function onState(s) {
    state = s;
    ui.states++;
    while (cams.length < s.cameras.length) cams.push(camCard(cams.length, s.cameras[cams.length]));
    // How old the newest frame is when its state reaches the page (same machine, same clock).
    const newest = s.cameras.reduce((m, c) => (c.frame_unix_ms === null ? m : Math.max(m, c.frame_unix_ms)), -Infinity);
    if (isFinite(newest)) { ui.latencies.push(Date.now() - newest); if (ui.latencies.length > 1000) ui.latencies.shift(); }
    schedule();
  }

  function connect() {
    const ws = new WebSocket(wsUrl);
    ws.binaryType = "arraybuffer";
    ws.onopen = () => { $("conn").textContent = "live"; $("conn").className = "ok"; };
    ws.onclose = () => { $("conn").textContent = "disconnected, retrying"; $("conn").className = "bad"; setTimeout(connect, 1000); };
    ws.onmessage = (m) => {
      if (typeof m.data !== "string") return onThumbnail(m.data);
      const msg = JSON.parse(m.data);
      if (msg.kind === "room") { room = msg; ui.rooms++; roomDirty = true; schedule(); }
      else if (msg.kind === "state") onState(msg);
    };
  }

  // Orbit and zoom the 3D view.
  const v3 = $("view3d");
  let drag = null;
  v3.addEventListener("mousedown", (e) => { drag = [e.clientX, e.clientY]; });
  window.addEventListener("mouseup", () => { drag = null; });
  window.addEventListener("mousemove", (e) => {
    if (!drag) return;
    view.yaw += (e.clientX - drag[0]) * 0.01;
    view.pitch = Math.max(-1.4, Math.min(1.4, view.pitch + (e.clientY - drag[1]) * 0.01));
    drag = [e.clientX, e.clientY];
    roomDirty = true;
    schedule();
  });
  v3.addEventListener("wheel", (e) => { e.preventDefault(); view.dist = Math.max(1, Math.min(40, view.dist * (e.deltaY > 0 ? 1.1 : 0.9))); roomDirty = true; schedule(); }, { passive: false });

  connect();
  schedule();
})();
