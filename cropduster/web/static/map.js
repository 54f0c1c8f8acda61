// The cropduster live map: draws the field, the grids, the drones, goals, cells and readings on
// a <canvas> in the field's local metres (no library; map tiles only when the server names a
// basemap, from the user's --web-tiles, each tile placed by its edges in local metres, the
// heat map then half transparent over it). Live mode listens to the
// server's WebSocket; playback mode runs its own clock and reads /api/frame. The page never
// sends anything but GET requests. What is drawn is also kept in window.cropdusterMap (and in
// data- attributes of the drone rows) so that tests can read it.
"use strict";
(function () {
  const token = new URLSearchParams(location.search).get("token");
  const q = (extra) => { const p = new URLSearchParams(extra || {}); if (token) p.set("token", token); return "?" + p; };
  const view = window.cropdusterMap = {
    mode: "connecting", field: null, state: null, heat: null, t: null, heatVersion: 0, heatSum: null,
    drones: [], interventions: [], frames: 0, playing: false,
  };
  const $ = (id) => document.getElementById(id);
  const map = $("map"), truth = $("truth");

  function transform(canvas) {
    const [x0, y0, x1, y1] = view.field.bounds, m = 12;
    const s = Math.min((canvas.width - 2 * m) / (x1 - x0), (canvas.height - 2 * m) / (y1 - y0));
    return { s, px: (x) => m + (x - x0) * s, py: (y) => canvas.height - m - (y - y0) * s };
  }

  function heatColour(f) { // 0..1 -> white, yellow, red
    f = Math.max(0, Math.min(1, f));
    const g = f < 0.5 ? 255 : Math.round(255 * (1 - (f - 0.5) * 1.6));
    const b = Math.round(255 * Math.max(0, 1 - 2 * f));
    return [255, g, b, 255];
  }

  // A grid as an image of nx x ny pixels, scaled onto its cells (no seams between cells).
  function drawGrid(ctx, T, grid, colour) {
    if (!grid) return;
    const vmax = grid.vmax > 0 ? grid.vmax : 1, img = new ImageData(grid.nx, grid.ny);
    for (let j = 0; j < grid.ny; j++) {
      for (let i = 0; i < grid.nx; i++) {
        const v = grid.values[j * grid.nx + i];
        if (v === null || v === undefined) continue;
        const c = colour(v / vmax);
        if (!c) continue;
        const o = 4 * ((grid.ny - 1 - j) * grid.nx + i); // image rows run north to south
        img.data[o] = c[0]; img.data[o + 1] = c[1]; img.data[o + 2] = c[2]; img.data[o + 3] = c[3];
      }
    }
    const off = document.createElement("canvas");
    off.width = grid.nx; off.height = grid.ny; off.getContext("2d").putImageData(img, 0, 0);
    const x0 = grid.x0 - grid.dx / 2, y1 = grid.y0 + (grid.ny - 0.5) * grid.dy;
    ctx.imageSmoothingEnabled = false;
    ctx.drawImage(off, T.px(x0), T.py(y1), grid.nx * grid.dx * T.s, grid.ny * grid.dy * T.s);
  }

  function ring(ctx, T, pts) {
    ctx.beginPath();
    pts.forEach(([x, y], k) => (k ? ctx.lineTo(T.px(x), T.py(y)) : ctx.moveTo(T.px(x), T.py(y))));
    ctx.closePath();
  }

  function outline(ctx, T) {
    ctx.lineWidth = 2; ctx.strokeStyle = "#2d5a27"; ring(ctx, T, view.field.polygon); ctx.stroke();
    for (const z of view.field.no_spray) {
      ring(ctx, T, z); ctx.fillStyle = "rgba(120,120,120,0.35)"; ctx.fill();
      ctx.strokeStyle = "#555"; ctx.lineWidth = 1.5; ctx.stroke();
    }
  }

  // The basemap's tiles as images, asked for once when the field arrives (none without one).
  function loadTiles(f) {
    if (view.tiles !== undefined) return; // a reconnect sends the same field again
    view.tiles = [];
    if (!f.basemap) return;
    const credit = $("tiles-credit"); // the tiles' provider, whose terms usually ask to be named
    credit.textContent = "map tiles: " + new URL(f.basemap.template.replace(/[{}]/g, "")).host;
    credit.hidden = false;
    for (const t of f.basemap.tiles) {
      const img = new Image();
      img.onload = () => { t.loaded = true; view.tilesLoaded = (view.tilesLoaded || 0) + 1; draw(); };
      img.src = t.url;
      view.tiles.push({ tile: t, img });
    }
  }

  function drawTiles(ctx, T) {
    for (const { tile: t, img } of view.tiles || []) {
      if (!t.loaded) continue;
      ctx.imageSmoothingEnabled = true;
      ctx.drawImage(img, T.px(t.x0_m), T.py(t.y1_m), (t.x1_m - t.x0_m) * T.s, (t.y1_m - t.y0_m) * T.s);
    }
  }

  function draw() {
    if (!view.field) return;
    const ctx = map.getContext("2d"), T = transform(map), st = view.state, heat = view.heat;
    ctx.clearRect(0, 0, map.width, map.height);
    drawTiles(ctx, T);
    if (heat) {
      ctx.globalAlpha = view.field.basemap ? 0.55 : 1.0;
      drawGrid(ctx, T, heat.estimate, heatColour);
      ctx.globalAlpha = 1.0;
      drawGrid(ctx, T, heat.coverage, (f) => (f > 0 ? [30, 90, 220, Math.round(255 * (0.15 + 0.45 * f))] : null));
    }
    outline(ctx, T);
    if (st) {
      ctx.setLineDash([4, 3]); ctx.strokeStyle = "#444"; ctx.lineWidth = 1;
      for (const c of st.cells) if (c.length) { ring(ctx, T, c); ctx.stroke(); }
      ctx.setLineDash([]);
      for (const r of st.readings) {
        const x = T.px(r.x_m), y = T.py(r.y_m);
        if (r.rejected) {
          ctx.strokeStyle = "#d00"; ctx.lineWidth = 2; ctx.beginPath();
          ctx.moveTo(x - 4, y - 4); ctx.lineTo(x + 4, y + 4); ctx.moveTo(x + 4, y - 4); ctx.lineTo(x - 4, y + 4); ctx.stroke();
        } else { ctx.fillStyle = "rgba(0,0,0,0.35)"; ctx.fillRect(x - 1, y - 1, 2, 2); }
      }
      ctx.strokeStyle = "#111"; ctx.lineWidth = 2;
      for (const [gx, gy] of st.goals) {
        const x = T.px(gx), y = T.py(gy); ctx.beginPath();
        ctx.moveTo(x - 5, y - 5); ctx.lineTo(x + 5, y + 5); ctx.moveTo(x + 5, y - 5); ctx.lineTo(x - 5, y + 5); ctx.stroke();
      }
      if (st.refill) {
        ctx.strokeStyle = "#080"; ctx.lineWidth = 2;
        for (const [sx, sy] of st.refill.stations) ctx.strokeRect(T.px(sx) - 6, T.py(sy) - 6, 12, 12);
      }
      for (const d of st.drones) drawDrone(ctx, T, d);
    }
    if (heat && heat.truth) {
      $("truth-figure").hidden = false;
      const tc = truth.getContext("2d"), TT = transform(truth);
      tc.clearRect(0, 0, truth.width, truth.height);
      drawGrid(tc, TT, heat.truth, heatColour); outline(tc, TT);
    }
  }

  function drawDrone(ctx, T, d) {
    if (d.x_m === null || d.y_m === null) return;
    const x = T.px(d.x_m), y = T.py(d.y_m);
    if (d.track.length > 1) {
      ctx.strokeStyle = "rgba(0,0,0,0.5)"; ctx.lineWidth = 1; ctx.beginPath();
      d.track.forEach(([tx, ty], k) => (k ? ctx.lineTo(T.px(tx), T.py(ty)) : ctx.moveTo(T.px(tx), T.py(ty))));
      ctx.lineTo(x, y); ctx.stroke();
    }
    if (d.pump) {
      ctx.fillStyle = "rgba(30,90,220,0.25)"; ctx.beginPath();
      ctx.arc(x, y, view.field.footprint_radius_m * T.s, 0, 2 * Math.PI); ctx.fill();
    }
    ctx.fillStyle = d.armed ? (d.pump ? "#06c" : "#222") : "#999";
    ctx.beginPath(); ctx.arc(x, y, 6, 0, 2 * Math.PI); ctx.fill();
    if (d.heading_deg !== null) {
      const a = (d.heading_deg * Math.PI) / 180; // compass: 0 north, 90 east
      ctx.strokeStyle = ctx.fillStyle; ctx.lineWidth = 2; ctx.beginPath(); ctx.moveTo(x, y);
      ctx.lineTo(x + 14 * Math.sin(a), y - 14 * Math.cos(a)); ctx.stroke();
    }
    ctx.fillStyle = "#000"; ctx.font = "bold 12px system-ui"; ctx.fillText(String(d.index + 1), x + 8, y - 8);
  }

  const fmt = (v, d, unit) => (v === null || v === undefined ? "-" : v.toFixed(d) + (unit || ""));

  function table() {
    const body = $("drones").tBodies[0], st = view.state;
    body.textContent = "";
    for (const d of st.drones) {
      const tr = body.insertRow();
      tr.className = "drone";
      tr.dataset.index = d.index; tr.dataset.x = d.x_m; tr.dataset.y = d.y_m;
      tr.dataset.pump = d.pump ? "1" : "0"; tr.dataset.mode = d.mode;
      const rf = st.refill, phase = rf ? rf.phases[d.index] : null;
      tr.dataset.refill = phase || "";
      const refill = rf ? `${phase.replace("_", " ")} (${rf.refills[d.index]})` : "-";
      const cells = [d.index + 1, d.mode, d.armed ? "yes" : "no", d.pump ? `on ${Math.round(100 * d.pump_fraction)}%` : "off",
        fmt(d.tank_pct, 0, "%"), refill, fmt(d.battery_pct, 0, "%"), fmt(d.link_age_s, 1, " s"),
        d.x_m === null ? "-" : `${d.x_m.toFixed(1)}, ${d.y_m.toFixed(1)}`];
      cells.forEach((c, k) => { const td = tr.insertCell(); td.textContent = c; if (k === 3 && d.pump) td.className = "on";
        if (k === 7 && d.link_age_s !== null && d.link_age_s > 2) td.className = "stale"; });
    }
    refillPanel(st.refill);
    const ol = $("interventions");
    ol.textContent = "";
    for (const iv of st.interventions) {
      const li = document.createElement("li");
      li.className = "intervention"; li.dataset.rule = iv.rule;
      li.textContent = `${iv.t_s.toFixed(1)} s  ${iv.vehicle === null ? "team" : "drone " + (iv.vehicle + 1)}: ${iv.rule}${iv.detail ? " (" + iv.detail + ")" : ""}`;
      ol.appendChild(li);
    }
    $("clock").textContent = st.t_s.toFixed(1);
    $("lag").textContent = st.lag_s === null ? (view.lagNote || "-") : st.lag_s.toFixed(3) + " s";
  }

  // The tender's queue in serving order and who holds a slot; hidden while nobody is away.
  function refillPanel(rf) {
    const box = $("refill"), ol = $("queue");
    const away = rf ? rf.phases.some((p) => p !== "flying") : false;
    box.hidden = !away;
    ol.textContent = "";
    if (!rf) return;
    $("serving").textContent = rf.serving.length
      ? "at the station: " + rf.serving.map((i) => "drone " + (i + 1)).join(", ") : "station free";
    for (const q of rf.queue) {
      const li = document.createElement("li");
      li.className = "queued"; li.dataset.vehicle = q.vehicle;
      li.textContent = `drone ${q.vehicle + 1}: waiting ${q.waiting_s.toFixed(0)} s`;
      ol.appendChild(li);
    }
  }

  // A state message may carry only some fields (the server sends the slow ones about once a
  // second): what it carries replaces the same fields of the state drawn.
  function onState(part) {
    const st = view.state = Object.assign({ goals: [], cells: [], readings: [], interventions: [], drones: [] },
      view.state, part);
    view.interventions = st.interventions;
    if (part.t_s === undefined) { if (st.t_s !== undefined) { table(); draw(); } return; }
    view.t = st.t_s; view.frames += 1;
    view.drones = st.drones.map((d) => ({ index: d.index, sysid: d.sysid, x: d.x_m, y: d.y_m, pump: d.pump, mode: d.mode, armed: d.armed }));
    table(); draw();
    document.body.dataset.t = st.t_s;
  }

  function onHeat(h) {
    view.heat = h; view.heatVersion += 1;
    view.heatSum = h.estimate ? h.estimate.values.reduce((a, v) => a + (v || 0), 0) : null;
    view.coverageSum = h.coverage ? h.coverage.values.reduce((a, v) => a + (v || 0), 0) : null;
    $("estimate-label").textContent = h.estimate_label || "estimate";
    draw();
  }

  function onField(f) {
    view.field = f; $("name").textContent = f.name; loadTiles(f); draw();
  }

  function status(text, bad) { const s = $("status"); s.textContent = text; s.className = bad ? "bad" : ""; }

  function live() {
    const ws = new WebSocket(`${location.protocol === "https:" ? "wss" : "ws"}://${location.host}/ws${q()}`);
    ws.onopen = () => status("live");
    ws.onclose = () => { status("disconnected: retrying", true); setTimeout(live, 2000); };
    ws.onmessage = (ev) => {
      const m = JSON.parse(ev.data);
      if (m.type === "field") onField(m.data);
      else if (m.type === "state") onState(m.data);
      else if (m.type === "heat") onHeat(m.data);
    };
  }

  function playback(meta) {
    $("playback").hidden = false;
    if (meta.lag_p99_s !== null && meta.lag_p99_s !== undefined) view.lagNote = `p99 ${meta.lag_p99_s.toFixed(3)} s over the run`;
    onField(meta.field);
    const slider = $("slider"), speed = $("speed"), play = $("play");
    slider.min = meta.t_start_s; slider.max = meta.t_end_s; slider.value = meta.t_start_s;
    for (const s of [1, 2, 5, 10, 20, 50, 100, meta.speed].filter((v, k, a) => a.indexOf(v) === k).sort((a, b) => a - b)) {
      const o = document.createElement("option"); o.value = s; o.textContent = s + "x"; o.selected = s === meta.speed; speed.appendChild(o);
    }
    let t = meta.t_start_s, last = performance.now(), heatAt = -Infinity, busy = false, seek = true;
    view.playing = true;
    play.onclick = () => { view.playing = !view.playing; play.textContent = view.playing ? "pause" : "play"; };
    slider.oninput = () => { t = parseFloat(slider.value); seek = true; };
    status(`playback of ${meta.run}`);
    async function tick() {
      const now = performance.now();
      if (view.playing) t = Math.min(meta.t_end_s, t + ((now - last) / 1000) * parseFloat(speed.value));
      last = now;
      if (!busy && (view.playing || seek)) {
        busy = true;
        const wantHeat = seek || now - heatAt >= 1000 || !view.playing;
        try {
          const r = await fetch(`/api/frame${q({ t: t.toFixed(3), heat: wantHeat ? "1" : "0" })}`);
          const m = await r.json();
          onState(m.data.state);
          if (m.data.heat) { onHeat(m.data.heat); heatAt = now; }
          slider.value = t; seek = false;
          if (t >= meta.t_end_s && view.playing) { view.playing = false; play.textContent = "play"; view.ended = true; }
        } catch (e) { status("playback: " + e, true); }
        busy = false;
      }
      setTimeout(tick, 200);
    }
    tick();
  }

  fetch(`/api/run${q()}`).then((r) => r.json()).then((m) => {
    view.mode = m.data.mode; document.body.dataset.mode = m.data.mode;
    if (m.data.mode === "playback") playback(m.data); else live();
  }).catch((e) => status("cannot reach the server: " + e, true));
})();
