// forecaster view: the page. Plain JavaScript and canvas 2D, no libraries, no build step.
// The server (forecaster/viewer/server.py) pushes "hello", "streams", "stream", "selected",
// "reply" and "error" messages over /ws; this page sends "select" and "control".
"use strict";

const CHAIN_COLOURS = {
  torso: "#b8c2cf",
  left_arm: "#ef6f4a",
  right_arm: "#3fa7e0",
  left_leg: "#f2b33d",
  right_leg: "#6cc06a",
};
const HISTORY_S = 30;
const HOME_VIEW = { yaw: 0.6, pitch: 0.25, distance: 3600 };

const state = {
  ws: null,
  meta: null,
  streams: [],
  feed: null,
  selected: null,
  detail: null,        // the latest "stream" message of the selected stream
  detailAt: 0,         // performance.now() when it came
  history: [],         // [t_s, service_ms, end_to_end_ms] of the selected stream
  lastPredSeq: null,
  nextId: 1,
  awaiting: null,      // {id, stream, revision}: the last control sent, until applied
  view: { ...HOME_VIEW },
  centre: null,        // smoothed pose centre (mm)
  floor: null,         // smoothed floor height (mm)
  drawn: 0,            // skeletons drawn so far (read by the browser test)
};

const $ = (id) => document.getElementById(id);

function escapeHtml(text) {
  return String(text).replace(/[&<>"']/g, (c) => (
    { "&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;", "'": "&#39;" }[c]));
}

function fmt(value, digits = 1) {
  return value === null || value === undefined ? "–" : Number(value).toFixed(digits);
}

// ---- connection ----------------------------------------------------------------------

function connect() {
  const ws = new WebSocket(`${location.protocol === "https:" ? "wss" : "ws"}://${location.host}/ws`);
  state.ws = ws;
  ws.onopen = () => {
    setBadge($("connection"), "connected", "good");
    if (state.selected) send({ type: "select", stream: state.selected });
  };
  ws.onclose = (event) => {
    const why = event.reason ? `: ${event.reason}` : "";
    setBadge($("connection"), `viewer disconnected${why}, reconnecting…`, "bad");
    setTimeout(connect, 1000);
  };
  ws.onmessage = (event) => {
    let message;
    try {
      message = JSON.parse(event.data);
    } catch (error) {
      return;
    }
    const handler = HANDLERS[message.type];
    if (handler) handler(message);
  };
}

function send(message) {
  if (state.ws && state.ws.readyState === WebSocket.OPEN) {
    state.ws.send(JSON.stringify(message));
    return true;
  }
  return false;
}

function setBadge(element, text, kind) {
  element.textContent = text;
  element.className = `badge ${kind || ""}`;
}

const HANDLERS = {
  hello(message) {
    state.meta = message;
    fillSelect($("action"), ["none", ...message.actions], "walking");
    fillSelect($("chain"), message.chains, "left_arm");
    fillSelect($("chain-action"), message.actions, "phoning");
    $("transition").max = message.horizon;
    $("transition").value = message.default_transition_frames;
    $("endpoints").textContent =
      `predictions ${message.predictions.join(", ")} · control ${message.control}`;
  },
  streams(message) {
    state.streams = message.streams;
    state.feed = message.feed;
    if (!state.selected && state.streams.length) select(state.streams[0].stream);
    renderStreams();
    renderFeed(message.late);
  },
  selected(message) {
    state.selected = message.stream;
  },
  stream(message) {
    if (message.stream !== state.selected) return;
    state.detail = message;
    state.detailAt = performance.now();
    const pred = message.prediction;
    if (pred && pred.seq !== state.lastPredSeq) {
      state.lastPredSeq = pred.seq;
      const t = performance.now() / 1000;
      state.history.push([t, pred.service_ms, pred.end_to_end_ms]);
      while (state.history.length && state.history[0][0] < t - HISTORY_S) state.history.shift();
      renderRevision(pred.controls);
    }
  },
  reply(message) {
    renderReply(message);
  },
  error(message) {
    const reply = $("reply");
    reply.className = "reply fail";
    reply.textContent = `viewer: ${message.error}`;
  },
};

function fillSelect(element, values, chosen) {
  element.innerHTML = values.map((v) => `<option value="${escapeHtml(v)}">${escapeHtml(v)}</option>`).join("");
  element.value = chosen;
}

function select(stream) {
  if (stream === state.selected) return;
  state.selected = stream;
  state.detail = null;
  state.history = [];
  state.lastPredSeq = null;
  state.centre = null;
  state.floor = null;
  send({ type: "select", stream });
  renderStreams();
}

// ---- the stream list -----------------------------------------------------------------

function controlsText(controls) {
  if (!controls) return "–";
  const overrides = Object.entries(controls.overrides || {}).map(([c, a]) => `${c}→${a}`);
  return [controls.action || "none", ...overrides].join(" · ");
}

function staleAfter() {
  return state.meta ? state.meta.config.stale_after_s : 1.0;
}

const rows = new Map();  // stream -> its <tr>, updated in place (a click never hits a stale row)

function streamRow(stream) {
  let row = rows.get(stream);
  if (!row) {
    row = document.createElement("tr");
    row.dataset.stream = stream;
    for (let k = 0; k < 7; k++) row.appendChild(document.createElement("td"));
    row.cells[5].className = "controls";
    rows.set(stream, row);
  }
  return row;
}

function renderStreams() {
  const body = $("streams").querySelector("tbody");
  const present = new Set();
  state.streams.forEach((s, index) => {
    present.add(s.stream);
    const row = streamRow(s.stream);
    const stale = s.age_s > staleAfter();
    row.classList.toggle("selected", s.stream === state.selected);
    row.classList.toggle("stale", stale);
    const texts = [
      s.stream,
      stale ? `no data ${fmt(s.age_s, 0)} s` : fmt(s.rate_hz, 1),
      `${fmt(s.service_ms.p50, 2)} / ${fmt(s.service_ms.p99, 2)}`,
      `${fmt(s.end_to_end_ms.p50, 1)} / ${fmt(s.end_to_end_ms.p99, 1)}`,
      String(s.skipped),
      controlsText(s.controls),
      s.revision ?? "–",
    ];
    texts.forEach((text, k) => {
      if (row.cells[k].textContent !== String(text)) row.cells[k].textContent = text;
    });
    if (body.children[index] !== row) body.insertBefore(row, body.children[index] || null);
  });
  for (const [stream, row] of rows) {
    if (!present.has(stream)) {
      row.remove();
      rows.delete(stream);
    }
  }
  $("no-streams").classList.toggle("hidden", state.streams.length > 0);
  $("stream-count").textContent = state.streams.length ? `(${state.streams.length})` : "";
  $("selected-name").textContent = state.selected || "no stream selected";
  $("target").textContent = $("all-streams").checked ? "all streams" : (state.selected || "—");
}

function renderFeed(late) {
  const feed = state.feed;
  if (!feed) return;
  let text = `${feed.streams} streams`;
  let kind = "good";
  if (feed.silent_s === null) {
    text = "no data from the service yet";
    kind = "warn";
  } else if (feed.silent_s > staleAfter()) {
    text = `no data for ${fmt(feed.silent_s, 0)} s: is the service running?`;
    kind = "bad";
  }
  if (feed.rejected) text += ` · ${feed.rejected} undecodable`;
  if (feed.ignored) text += ` · ${feed.ignored} ignored (too many streams)`;
  if (late) text += ` · ${late} updates dropped (slow tab)`;
  setBadge($("feed"), text, kind);
}

// ---- the 3D view ---------------------------------------------------------------------

function projector(canvas) {
  const { yaw, pitch, distance } = state.view;
  const cy = Math.cos(yaw), sy = Math.sin(yaw), cp = Math.cos(pitch), sp = Math.sin(pitch);
  const focal = canvas.height * 1.6;
  const c = state.centre || [0, 0, 0];
  return (x, y, z) => {
    const dx = x - c[0], dy = y - c[1], dz = z - c[2];
    const rx = cy * dx + sy * dz;          // turn about the vertical (y up)
    const rz = -sy * dx + cy * dz;
    const ry = cp * dy - sp * rz;          // then tilt
    const depth = distance + sp * dy + cp * rz;
    const scale = focal / Math.max(depth, 50);
    return [canvas.width / 2 + rx * scale, canvas.height / 2 - ry * scale, depth];
  };
}

function updateCentre(joints) {
  let sx = 0, sy = 0, sz = 0, low = Infinity;
  const n = joints.length / 3;
  for (let j = 0; j < n; j++) {
    sx += joints[3 * j]; sy += joints[3 * j + 1]; sz += joints[3 * j + 2];
    low = Math.min(low, joints[3 * j + 1]);
  }
  const target = [sx / n, sy / n, sz / n];
  // smoothed, so the figure moves within a steady frame instead of the frame jittering
  state.centre = state.centre ? state.centre.map((v, i) => v + 0.08 * (target[i] - v)) : target;
  state.floor = state.floor === null ? low : Math.min(low, state.floor + 0.02 * (low - state.floor));
}

function drawFloor(ctx, project) {
  if (state.floor === null) return;
  const c = state.centre, y = state.floor, step = 250, half = 1500;
  ctx.strokeStyle = "rgba(120, 135, 155, 0.22)";
  ctx.lineWidth = 1;
  for (let k = -half; k <= half; k += step) {
    for (const [a, b] of [[[k, -half], [k, half]], [[-half, k], [half, k]]]) {
      const p = project(c[0] + a[0], y, c[2] + a[1]);
      const q = project(c[0] + b[0], y, c[2] + b[1]);
      ctx.beginPath(); ctx.moveTo(p[0], p[1]); ctx.lineTo(q[0], q[1]); ctx.stroke();
    }
  }
}

function drawPose(ctx, project, joints, offset, layout, style) {
  for (const [parent, child] of layout.edges) {
    const chain = layout.joint_chain[child];
    const a = project(joints[offset + 3 * parent], joints[offset + 3 * parent + 1], joints[offset + 3 * parent + 2]);
    const b = project(joints[offset + 3 * child], joints[offset + 3 * child + 1], joints[offset + 3 * child + 2]);
    const overridden = style.overrides && chain in style.overrides;
    ctx.strokeStyle = CHAIN_COLOURS[chain] || "#ffffff";
    ctx.globalAlpha = style.alpha;
    ctx.lineWidth = style.width * (overridden ? 1.6 : 1);
    ctx.setLineDash(overridden && style.dashOverrides ? [6, 4] : []);
    ctx.beginPath(); ctx.moveTo(a[0], a[1]); ctx.lineTo(b[0], b[1]); ctx.stroke();
  }
  ctx.setLineDash([]);
  ctx.globalAlpha = 1;
}

function drawJoints(ctx, project, joints, layout) {
  ctx.fillStyle = "#ffffff";
  for (let j = 0; j < layout.joint_chain.length; j++) {
    const p = project(joints[3 * j], joints[3 * j + 1], joints[3 * j + 2]);
    ctx.beginPath(); ctx.arc(p[0], p[1], 2.6, 0, 2 * Math.PI); ctx.fill();
  }
}

function labelOverrides(ctx, project, joints, layout, overrides) {
  ctx.font = "600 13px system-ui, sans-serif";
  for (const [chain, action] of Object.entries(overrides)) {
    const members = layout.joint_chain.map((c, j) => (c === chain ? j : -1)).filter((j) => j >= 0);
    if (!members.length) continue;
    const end = members[members.length - 1];
    const p = project(joints[3 * end], joints[3 * end + 1], joints[3 * end + 2]);
    ctx.fillStyle = CHAIN_COLOURS[chain];
    ctx.fillText(`${chain} → ${action}`, p[0] + 8, p[1] - 6);
  }
}

function drawSkeleton() {
  const canvas = $("skeleton");
  const ctx = canvas.getContext("2d");
  ctx.clearRect(0, 0, canvas.width, canvas.height);
  const detail = state.detail;
  if (!detail || !state.meta) return;
  const frame = detail.frame, pred = detail.prediction;
  const observed = frame || null;
  if (observed) updateCentre(observed.joints);
  else if (pred) updateCentre(pred.joints.slice(0, pred.joints.length / pred.horizon));
  const project = projector(canvas);
  drawFloor(ctx, project);
  const overrides = pred ? pred.controls.overrides || {} : {};
  if (pred) {
    const layout = state.meta.layouts[pred.layout];
    const size = layout.joint_chain.length * 3;
    for (let i = pred.horizon - 1; i >= 0; i--) {   // the far future first, the nearest on top
      const alpha = 0.07 + 0.38 * (1 - i / pred.horizon);
      drawPose(ctx, project, pred.joints, i * size, layout, { alpha, width: 2, overrides, dashOverrides: true });
    }
  }
  if (observed) {
    const layout = state.meta.layouts[observed.layout];
    drawPose(ctx, project, observed.joints, 0, layout, { alpha: 1, width: 3.2, overrides });
    drawJoints(ctx, project, observed.joints, layout);
    labelOverrides(ctx, project, observed.joints, layout, overrides);
  }
  state.drawn += 1;
  document.body.dataset.drawn = String(state.drawn);
  renderLegend(overrides);
  const info = [];
  if (frame) info.push(`frame ${frame.seq}`);
  if (pred) info.push(`prediction ${pred.seq} (${pred.horizon} frames) · ${controlsText(pred.controls)}`);
  $("selected-info").textContent = info.join(" · ");
}

function renderLegend(overrides) {
  if (!state.meta) return;
  const key = JSON.stringify(overrides);
  if (renderLegend.key === key) return;
  renderLegend.key = key;
  $("legend").innerHTML = state.meta.chains.map((chain) => {
    const mark = chain in overrides ? ` <span class="override">override: ${escapeHtml(overrides[chain])}</span>` : "";
    return `<span class="item"><span class="swatch" style="background:${CHAIN_COLOURS[chain]}"></span>${chain}${mark}</span>`;
  }).join("");
}

function renderGap() {
  const gap = $("gap");
  let text = "";
  if (!state.ws || state.ws.readyState !== WebSocket.OPEN) {
    text = "viewer disconnected: reconnecting…";
  } else if (state.selected) {
    const entry = state.streams.find((s) => s.stream === state.selected);
    if (!entry) text = `no stream ${state.selected} (yet)`;
    else if (entry.age_s > staleAfter()) text = `no data for ${fmt(entry.age_s, 0)} s`;
  }
  gap.textContent = text;
  gap.classList.toggle("hidden", !text);
}

// ---- the latency plot ----------------------------------------------------------------

function drawLatency() {
  const canvas = $("latency");
  const ctx = canvas.getContext("2d");
  const w = canvas.width, h = canvas.height, left = 44, bottom = 18, top = 8;
  ctx.clearRect(0, 0, w, h);
  const now = performance.now() / 1000;
  const points = state.history.filter((p) => p[0] >= now - HISTORY_S);
  const values = points.flatMap((p) => [p[1], p[2]]).filter((v) => Number.isFinite(v)).sort((a, b) => a - b);
  const high = values.length ? values[Math.floor(0.99 * (values.length - 1))] : 10;
  const yMax = Math.max(1, niceCeil(high * 1.15));
  const x = (t) => left + ((t - (now - HISTORY_S)) / HISTORY_S) * (w - left - 6);
  const y = (v) => top + (1 - Math.min(v, yMax) / yMax) * (h - top - bottom);
  ctx.font = "11px system-ui, sans-serif";
  ctx.fillStyle = "#8d97a5";
  ctx.strokeStyle = "rgba(120, 135, 155, 0.25)";
  for (let k = 0; k <= 4; k++) {
    const v = (yMax * k) / 4;
    ctx.beginPath(); ctx.moveTo(left, y(v)); ctx.lineTo(w - 6, y(v)); ctx.stroke();
    ctx.fillText(v.toFixed(v < 10 ? 1 : 0), 4, y(v) + 4);
  }
  for (let s = 0; s <= HISTORY_S; s += 10) ctx.fillText(`-${HISTORY_S - s} s`, x(now - HISTORY_S + s) - 12, h - 4);
  const series = [[1, "#5aa9e6", "service (receive→publish)"], [2, "#e8a93a", "end to end (capture→here)"]];
  series.forEach(([index, colour, name], n) => {
    ctx.strokeStyle = colour;
    ctx.lineWidth = 1.5;
    ctx.beginPath();
    points.forEach((p, i) => (i ? ctx.lineTo(x(p[0]), y(p[index])) : ctx.moveTo(x(p[0]), y(p[index]))));
    ctx.stroke();
    ctx.fillStyle = colour;
    ctx.fillText(name, left + 10 + n * 190, top + 12);
  });
}

function niceCeil(v) {
  const p = Math.pow(10, Math.floor(Math.log10(v)));
  return [1, 2, 5, 10].map((m) => m * p).find((c) => c >= v);
}

// ---- the control panel ---------------------------------------------------------------

function target() {
  return $("all-streams").checked ? null : state.selected;
}

function control(cmd, params) {
  const id = state.nextId++;
  const message = { type: "control", id, cmd, stream: target(), ...params };
  if (!send(message)) {
    renderReply({ id, reply: { ok: false, error: "not connected to the viewer", source: "page" } });
    return;
  }
  state.awaiting = { id, stream: message.stream, revision: null };
  $("reply").className = "reply dim";
  $("reply").textContent = `sent ${cmd}${message.stream ? ` to ${message.stream}` : " to all streams"}…`;
  $("applied").textContent = "";
}

function renderReply(message) {
  const reply = message.reply;
  const box = $("reply");
  box.className = `reply ${reply.ok ? "ok" : "fail"}`;
  const source = reply.source === "service" ? "service" : reply.source || "viewer";
  if (reply.ok) {
    const controls = (reply.state && reply.state.controls) || {};
    const stream = reply.stream || state.selected;
    const mine = controls[stream];
    const revision = mine ? mine.revision : null;
    box.textContent = `${source}: ok ${reply.cmd}` +
      (mine ? `\n${controlsText(mine)}, revision ${revision}` : `\n${Object.keys(controls).length} streams changed`);
    if (state.awaiting && state.awaiting.id === message.id) state.awaiting.revision = revision;
  } else {
    const choices = reply.choices && reply.choices.length ? `\nchoices: ${reply.choices.join(", ")}` : "";
    box.textContent = `${source}: ${reply.code ? `${reply.code}: ` : ""}${reply.error}${choices}`;
    if (state.awaiting && state.awaiting.id === message.id) state.awaiting = null;
  }
  if (state.detail && state.detail.prediction) renderRevision(state.detail.prediction.controls);
}

function renderRevision(controls) {
  $("current-revision").textContent = controls ? `${controls.revision} (${controlsText(controls)})` : "—";
  const awaiting = state.awaiting;
  if (!awaiting || awaiting.revision === null || !controls) return;
  const applied = $("applied");
  if (controls.revision >= awaiting.revision) {
    applied.className = "good";
    applied.textContent = `predictions now report revision ${controls.revision}`;
    state.awaiting = null;
  } else {
    applied.className = "dim";
    applied.textContent = `waiting for predictions with revision ${awaiting.revision}…`;
  }
}

function wireControls() {
  $("set-action").onclick = () => {
    const action = $("action").value;
    control("set_action", {
      action: action === "none" ? null : action,
      transition_frames: parseInt($("transition").value, 10),
    });
  };
  $("override").onclick = () => control("override_chain", { overrides: { [$("chain").value]: $("chain-action").value } });
  $("clear-overrides").onclick = () => control("clear_overrides", {});
  $("reset").onclick = () => control("reset", {});
  $("all-streams").onchange = renderStreams;
  $("streams").addEventListener("click", (event) => {
    const row = event.target.closest("tr[data-stream]");
    if (row) select(row.dataset.stream);
  });
}

// ---- orbit and zoom ------------------------------------------------------------------

function wireOrbit() {
  const canvas = $("skeleton");
  let drag = null;
  canvas.addEventListener("pointerdown", (e) => {
    drag = { x: e.clientX, y: e.clientY };
    canvas.setPointerCapture(e.pointerId);
  });
  canvas.addEventListener("pointermove", (e) => {
    if (!drag) return;
    state.view.yaw += (e.clientX - drag.x) * 0.008;
    state.view.pitch = Math.max(-1.4, Math.min(1.4, state.view.pitch + (e.clientY - drag.y) * 0.008));
    drag = { x: e.clientX, y: e.clientY };
  });
  canvas.addEventListener("pointerup", () => { drag = null; });
  canvas.addEventListener("wheel", (e) => {
    e.preventDefault();
    state.view.distance = Math.max(800, Math.min(20000, state.view.distance * Math.exp(e.deltaY * 0.001)));
  }, { passive: false });
  canvas.addEventListener("dblclick", () => { state.view = { ...HOME_VIEW }; });
}

// ---- main loop -----------------------------------------------------------------------

function frame() {
  drawSkeleton();
  drawLatency();
  renderGap();
  requestAnimationFrame(frame);
}

wireControls();
wireOrbit();
connect();
requestAnimationFrame(frame);
