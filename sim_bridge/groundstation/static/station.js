// The station page: one WebSocket feed (/ws) of the whole view as JSON, drawn on a canvas and
// two tables. No libraries: it must work on a ship with no internet.
"use strict";

const PALETTE = ["#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2",
  "#17becf", "#bcbd22", "#7f7f7f", "#aec7e8", "#ffbb78", "#98df8a", "#ff9896", "#c5b0d5",
  "#c49c94", "#f7b6d2", "#9edae5", "#dbdb8d", "#c7c7c7"];
const HEADINGS = ["E", "NE", "N", "NW", "W", "SW", "S", "SE"];
// what tests and the bench read: frames drawn, and the age of each new event when drawn
window.station = { frames: 0, latencies: [], last: null };

const $ = (id) => document.getElementById(id);
const compass = (deg) => ["N", "NE", "E", "SE", "S", "SW", "W", "NW"][Math.round(deg / 45) % 8] + " " + Math.round(deg) + "°";
const colour = (i) => PALETTE[i % PALETTE.length];

function ramp(p) {  // P(target) -> RGB: pale blue (empty) through sand to red (target)
  const stops = [[222, 235, 247], [253, 212, 158], [203, 24, 29]];
  const s = p < 0.5 ? 0 : 1, f = p < 0.5 ? p * 2 : (p - 0.5) * 2;
  return stops[s].map((c, k) => Math.round(c + (stops[s + 1][k] - c) * f));
}

function drawMap(v) {
  const canvas = $("map"), ctx = canvas.getContext("2d");
  const cell = Math.max(2, Math.floor(Math.min(640 / v.width, 640 / v.height)));
  if (canvas.width !== v.width * cell) { canvas.width = v.width * cell; }
  if (canvas.height !== v.height * cell) { canvas.height = v.height * cell; }
  const level = Uint8Array.from(atob(v.map), (c) => c.charCodeAt(0));
  const img = ctx.createImageData(v.width, v.height);
  for (let i = 0; i < level.length; i++) {
    const rgb = level[i] === 0 ? [29, 43, 58] : ramp((level[i] - 1) / 254);
    img.data.set([rgb[0], rgb[1], rgb[2], 255], 4 * i);
  }
  const off = document.createElement("canvas");
  off.width = v.width; off.height = v.height;
  off.getContext("2d").putImageData(img, 0, 0);
  ctx.imageSmoothingEnabled = false;
  ctx.drawImage(off, 0, 0, canvas.width, canvas.height);
  const centre = (x, y) => [(x + 0.5) * cell, (y + 0.5) * cell];
  if (v.chart) drawChart(ctx, v, cell);
  ctx.lineWidth = 2;
  for (const c of v.declared) {  // declared targets: a white ring in a black one, seen on any cell
    const [px, py] = centre(c % v.width, Math.floor(c / v.width)), r = Math.max(5, cell * 1.1);
    for (const [style, width] of [["#000000", 4], ["#ffffff", 1.5]]) {
      ctx.strokeStyle = style; ctx.lineWidth = width;
      ctx.beginPath(); ctx.arc(px, py, r, 0, 2 * Math.PI); ctx.stroke();
    }
  }
  ctx.strokeStyle = "#f1c40f"; ctx.lineWidth = 1.5;
  for (const c of (v.completion || {}).needed || []) {  // open cells the completion test still needs
    const [px, py] = centre(c % v.width, Math.floor(c / v.width)), r = Math.max(2, cell * 0.45);
    ctx.strokeRect(px - r, py - r, 2 * r, 2 * r);
  }
  ctx.lineWidth = 2.5;
  for (const [x, y] of v.targets || []) {  // the truth, once the world has told it
    const [px, py] = centre(x, y), r = Math.max(4, cell * 0.6);
    ctx.fillStyle = "#2ecc71";
    ctx.beginPath();
    ctx.moveTo(px, py - r); ctx.lineTo(px + r, py); ctx.lineTo(px, py + r); ctx.lineTo(px - r, py);
    ctx.closePath(); ctx.fill();
  }
  for (const veh of v.vehicles) {
    if (veh.x === null) continue;
    ctx.strokeStyle = colour(veh.id); ctx.globalAlpha = 0.85;
    ctx.beginPath();
    veh.track.forEach(([x, y], k) => { const [px, py] = centre(x, y); k ? ctx.lineTo(px, py) : ctx.moveTo(px, py); });
    ctx.stroke(); ctx.globalAlpha = 1;
    const [px, py] = centre(veh.x, veh.y), a = veh.heading * Math.PI / 4, r = Math.max(8, cell * 1.8);
    ctx.fillStyle = veh.link === "lost" ? "#7f8c8d" : colour(veh.id);
    ctx.strokeStyle = "#000";
    ctx.beginPath();  // a triangle pointing along the heading (north is up, y grows south)
    ctx.moveTo(px + r * Math.cos(a), py - r * Math.sin(a));
    ctx.lineTo(px + r * 0.6 * Math.cos(a + 2.5), py - r * 0.6 * Math.sin(a + 2.5));
    ctx.lineTo(px + r * 0.6 * Math.cos(a - 2.5), py - r * 0.6 * Math.sin(a - 2.5));
    ctx.closePath(); ctx.fill(); ctx.lineWidth = 1.5; ctx.stroke(); ctx.lineWidth = 2.5;
    ctx.font = "bold 13px system-ui"; ctx.fillStyle = "#000";
    ctx.fillText(String(veh.id) + (veh.link === "lost" ? " lost" : ""), px + r * 0.8, py - r * 0.8);
  }
}

function drawChart(ctx, v, cell) {  // land, the coastline, a scale bar, north and lat/lon ticks
  const bits = Uint8Array.from(atob(v.chart.land), (c) => c.charCodeAt(0));
  const land = (x, y) => x < 0 || y < 0 || x >= v.width || y >= v.height ? false
    : (bits[(y * v.width + x) >> 3] >> (7 - ((y * v.width + x) & 7))) & 1;
  ctx.fillStyle = "#6e6045";
  for (let y = 0; y < v.height; y++) for (let x = 0; x < v.width; x++) if (land(x, y)) ctx.fillRect(x * cell, y * cell, cell, cell);
  ctx.strokeStyle = "#f5e6c8"; ctx.lineWidth = 1.5; ctx.beginPath();
  for (let y = 0; y < v.height; y++) for (let x = 0; x < v.width; x++) {
    if (land(x, y)) continue;  // a water cell's sides that face land are the coast
    if (land(x - 1, y)) { ctx.moveTo(x * cell, y * cell); ctx.lineTo(x * cell, (y + 1) * cell); }
    if (land(x + 1, y)) { ctx.moveTo((x + 1) * cell, y * cell); ctx.lineTo((x + 1) * cell, (y + 1) * cell); }
    if (land(x, y - 1)) { ctx.moveTo(x * cell, y * cell); ctx.lineTo((x + 1) * cell, y * cell); }
    if (land(x, y + 1)) { ctx.moveTo(x * cell, (y + 1) * cell); ctx.lineTo((x + 1) * cell, (y + 1) * cell); }
  }
  ctx.stroke();
  const nice = [50, 100, 200, 500, 1000, 2000, 5000, 10000];
  const metres = nice.find((m) => m / v.chart.cell_m * cell >= 60) || nice[nice.length - 1];
  const len = metres / v.chart.cell_m * cell, x0 = 10, y0 = v.height * cell - 12;
  ctx.fillStyle = "#000"; ctx.fillRect(x0 - 2, y0 - 14, len + 4, 20);
  ctx.strokeStyle = "#fff"; ctx.lineWidth = 2; ctx.beginPath();
  ctx.moveTo(x0, y0); ctx.lineTo(x0 + len, y0); ctx.moveTo(x0, y0 - 4); ctx.lineTo(x0, y0 + 4);
  ctx.moveTo(x0 + len, y0 - 4); ctx.lineTo(x0 + len, y0 + 4); ctx.stroke();
  ctx.font = "11px system-ui"; ctx.fillStyle = "#fff";
  ctx.fillText(metres >= 1000 ? metres / 1000 + " km" : metres + " m", x0 + 4, y0 - 4);
  // north: grid x points along bearing_deg (clockwise from north), grid y 90 degrees further
  const b = v.chart.bearing_deg * Math.PI / 180, nx = Math.cos(b), ny = -Math.sin(b);  // north on the canvas
  const ax = v.width * cell - 40, ay = 40, r = 16;
  ctx.strokeStyle = "#fff"; ctx.lineWidth = 2; ctx.beginPath();
  ctx.moveTo(ax - nx * r, ay - ny * r); ctx.lineTo(ax + nx * r, ay + ny * r); ctx.stroke();
  ctx.fillText("N", ax + nx * (r + 8) - 4, ay + ny * (r + 8) + 4);
  ctx.font = "10px system-ui";
  for (const [x, y, lat, lon] of v.chart.ticks) {
    const px = Math.min(Math.max((x + 0.5) * cell, 2), v.width * cell - 110), py = Math.min(Math.max((y + 0.5) * cell, 12), v.height * cell - 30);
    ctx.fillStyle = "#000"; ctx.fillRect(px - 1, py - 10, 108, 13);
    ctx.fillStyle = "#fff"; ctx.fillText(lat.toFixed(4) + ", " + lon.toFixed(4), px + 1, py);
  }
}

const fmt = {
  pct: (f) => (100 * f).toFixed(1) + " %",
  secs: (s) => (s === null ? "–" : s < 60 ? s.toFixed(1) + " s" : Math.floor(s / 60) + " min " + Math.round(s % 60) + " s"),
  drops: (d) => { const n = Object.values(d).reduce((a, b) => a + b, 0); return n ? n + " (" + Object.entries(d).map(([k, c]) => k + " " + c).join(", ") + ")" : "0"; },
};

function outcome(o) {  // in the words of the mission's protocol, as the command line says it
  if (!o) return "running";
  const ok = (o.protocol === "field" ? o.field_success : o.success) ? "success" : "failure";
  const crash = o.collided ? ", a collision" : "";
  if (o.protocol !== "field") return (o.found ? "targets found in " + o.search_time + " steps" : "not found") + crash + ": " + ok;
  if (!o.complete) return "not done by step " + o.steps + crash + ": " + ok;
  return "done at step " + o.field_time + crash + (o.collided ? "" : o.field_success ? ", exactly the targets declared" : ", not exactly the targets declared") + ": " + ok;
}

function drawRisk(c) {  // the two probabilities over the mission, log scale 1e-6..1, budgets dotted
  const canvas = $("risk"), ctx = canvas.getContext("2d"), w = canvas.width, h = canvas.height;
  ctx.clearRect(0, 0, w, h);
  if (!c || !c.history.length) return;
  const last = c.history[c.history.length - 1][0] || 1;
  const X = (k) => 30 + (w - 36) * k / last;
  const Y = (p) => 6 + (h - 20) * Math.min(6, -Math.log10(Math.max(p, 1e-6))) / 6;
  ctx.font = "10px system-ui"; ctx.fillStyle = "#9fb0c0";
  for (const e of [0, 2, 4, 6]) ctx.fillText("1e-" + e, 0, Y(10 ** -e) + 3);
  ctx.fillText("step " + last, w - 50, h - 2);
  for (const [idx, colour, budget] of [[1, "#3498db", c.max_false], [2, "#ff6b6b", c.max_missed]]) {
    ctx.strokeStyle = colour; ctx.setLineDash([2, 3]); ctx.lineWidth = 1;
    ctx.beginPath(); ctx.moveTo(30, Y(budget)); ctx.lineTo(w, Y(budget)); ctx.stroke();
    ctx.setLineDash([]); ctx.lineWidth = 1.5; ctx.beginPath();
    c.history.forEach((row, k) => { k ? ctx.lineTo(X(row[0]), Y(row[idx])) : ctx.moveTo(X(row[0]), Y(row[idx])); });
    ctx.stroke();
  }
}

function drawTables(v) {
  const p = v.progress;
  $("mission").textContent = `mission ${v.mission} · ${v.scenario} · ${v.n} vehicles · ${v.fusion} fusion · ${v.protocol} protocol`;
  const done = v.world.state === "done";  // the world (or a bridge) ended it: gone is expected
  $("world").textContent = done ? "mission complete" : "world " + (v.world.alive === null ? "?" : v.world.alive ? v.world.state : "gone");
  $("world").className = "badge " + (done || v.world.alive ? "ok" : v.world.alive === false ? "bad" : "");
  $("step").textContent = p.step < 0 ? "–" : `${p.step} / ${p.k_max}`;
  $("step").dataset.step = p.step;
  $("searched").textContent = fmt.pct(p.searched);
  $("undecided").textContent = p.undecided;
  $("declared").textContent = p.declared;
  $("elapsed").textContent = fmt.secs(p.elapsed);
  $("outcome").textContent = outcome(p.outcome);
  $("outcome").dataset.state = v.world.state;
  const c = v.completion;
  if (c) {
    const prob = (p, budget) => (p < 1e-4 ? p.toExponential(1) : p.toFixed(4)) + " (≤ " + budget + ")";
    $("p_false").textContent = prob(c.p_false, c.max_false);
    $("p_missed").textContent = prob(c.p_missed, c.max_missed);
    $("needed").textContent = `${c.needed.length} likely, ${c.open} open` + (c.complete ? " · DONE" : "");
    $("p_missed").dataset.value = c.p_missed;
    drawRisk(c);
  }
  const body = document.querySelector("#vehicles tbody");
  while (body.rows.length > v.vehicles.length) body.deleteRow(-1);
  while (body.rows.length < v.vehicles.length) {
    const row = body.insertRow();
    row.className = "vehicle";
    for (let k = 0; k < 7; k++) row.insertCell();
    row.cells[3].className = "link";
  }
  v.vehicles.forEach((veh, i) => {
    const row = body.rows[i], c = row.cells;
    row.dataset.vehicle = veh.id;
    c[0].innerHTML = `<span class="dot" style="background:${colour(veh.id)}"></span>${veh.id}`;
    c[1].textContent = veh.x === null ? "–" : `(${veh.x}, ${veh.y})` + (veh.latlon ? ` ${veh.latlon[0].toFixed(6)}, ${veh.latlon[1].toFixed(6)}` : "");
    // a chart's grid is turned: its heading names the true course (bearing_deg - 45 h), a
    // rectangle's the grid's own direction (x east)
    c[2].textContent = veh.heading === null ? "–" : v.chart && v.chart.bearing_deg !== 90
      ? compass((v.chart.bearing_deg - 45 * veh.heading + 360) % 360) : HEADINGS[veh.heading];
    c[3].textContent = veh.link;
    c[3].className = "link " + veh.link;
    c[4].textContent = veh.age === null ? "–" : fmt.secs(veh.age);
    c[5].textContent = fmt.drops(veh.dropped) + " / agent " + fmt.drops(veh.agent_dropped);
    const b = veh.bridge;
    c[6].textContent = b ? `${b.mode || "?"}${b.armed ? " armed" : ""} · link ${b.link}${b.holding ? " · HOLD" : ""}` : "sim";
  });
  $("counters").textContent = `station: ${v.station.received} messages, dropped ${fmt.drops(v.station.dropped)}`;
}

function render(v) {
  drawMap(v);
  drawTables(v);
  const s = window.station;
  if (s.last === null || v.event_t !== s.last.event_t) s.latencies.push(Date.now() / 1000 - v.event_t);
  if (s.latencies.length > 5000) s.latencies.shift();
  s.last = v;
  s.frames += 1;
}

function connect() {
  const ws = new WebSocket((location.protocol === "https:" ? "wss://" : "ws://") + location.host + "/ws");
  ws.onopen = () => { $("feed").textContent = "live"; $("feed").className = "badge ok"; };
  ws.onmessage = (e) => render(JSON.parse(e.data));
  ws.onclose = () => {
    $("feed").textContent = "reconnecting"; $("feed").className = "badge bad";
    setTimeout(connect, 1000);
  };
}
connect();
