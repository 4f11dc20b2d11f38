// comanip: helpers shared by the console and the participant pages (no dependencies).
"use strict";

class ApiError extends Error {
  constructor(status, detail, body) { super(detail); this.status = status; this.body = body; }
}

async function api(method, path, body) {
  const opts = { method, headers: {}, credentials: "same-origin" };
  if (body !== undefined) { opts.headers["Content-Type"] = "application/json"; opts.body = JSON.stringify(body); }
  let response;
  try {
    response = await fetch(path, opts);
  } catch (err) {
    throw new ApiError(0, "the server cannot be reached", null);
  }
  const type = response.headers.get("content-type") || "";
  const data = type.includes("json") ? await response.json() : await response.text();
  if (!response.ok) {
    let detail = data && data.detail !== undefined ? data.detail : response.statusText;
    if (Array.isArray(detail)) detail = detail.map((d) => `${(d.loc || []).slice(1).join(".")}: ${d.msg}`).join("; ");
    throw new ApiError(response.status, String(detail), data);
  }
  return data;
}

// Build an element: h("div", {class: "x", onclick: f}, "text", child, ...). No innerHTML anywhere,
// so nothing a participant or operator typed is ever interpreted as markup.
function h(tag, attrs, ...children) {
  const el = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs || {})) {
    if (v === undefined || v === null || v === false) continue;
    if (k.startsWith("on")) el.addEventListener(k.slice(2), v);
    else if (k === "class") el.className = v;
    else if (k === "dataset") Object.assign(el.dataset, v);
    else if (v === true) el.setAttribute(k, "");
    else el.setAttribute(k, v);
  }
  for (const c of children.flat()) {
    if (c === undefined || c === null || c === false) continue;
    el.append(c instanceof Node ? c : document.createTextNode(String(c)));
  }
  return el;
}

const SVG_NS = "http://www.w3.org/2000/svg";
function s(tag, attrs, ...children) {
  const el = document.createElementNS(SVG_NS, tag);
  for (const [k, v] of Object.entries(attrs || {})) el.setAttribute(k, v);
  for (const c of children.flat()) if (c !== null && c !== undefined) el.append(c instanceof Node ? c : document.createTextNode(String(c)));
  return el;
}

// A Server-Sent-Event stream that reconnects by itself (after a server restart too), with the
// connection state reported to onState("live" | "down"). Handlers: {hello, telemetry, changed, safety}.
function liveStream(url, handlers, onState) {
  let source = null, closed = false, retry = 500;
  function open() {
    if (closed) return;
    source = new EventSource(url, { withCredentials: true });
    source.addEventListener("open", () => { retry = 500; onState && onState("live"); });
    for (const [name, fn] of Object.entries(handlers)) source.addEventListener(name, (e) => fn(JSON.parse(e.data)));
    source.addEventListener("error", () => {
      onState && onState("down");
      if (source.readyState === EventSource.CLOSED) {  // e.g. 401 or the server gone: try again
        source.close();
        setTimeout(open, retry);
        retry = Math.min(retry * 2, 5000);
      }
    });
  }
  open();
  return { close() { closed = true; if (source) source.close(); } };
}

// Whether this browser renders WebGL in software (no GPU: SwiftShader, llvmpipe, ...), where an
// embedded 3D view slows the whole page down.
function softwareRenderer() {
  try {
    const gl = document.createElement("canvas").getContext("webgl");
    if (!gl) return true;
    const info = gl.getExtension("WEBGL_debug_renderer_info");
    const renderer = String(info ? gl.getParameter(info.UNMASKED_RENDERER_WEBGL) : gl.getParameter(gl.RENDERER));
    const lose = gl.getExtension("WEBGL_lose_context");
    if (lose) lose.loseContext();
    return /swiftshader|llvmpipe|softpipe|software|basic render/i.test(renderer);
  } catch (err) {
    return true;
  }
}

function fmt(value, digits = 2) {
  return typeof value === "number" && Number.isFinite(value) ? value.toFixed(digits) : "–";
}

function debounce(fn, ms) {
  let t = null;
  return (...args) => { clearTimeout(t); t = setTimeout(() => fn(...args), ms); };
}

// One load at a time, in order: a call while one runs asks for one more run after it, so an
// older response can never land after (and overwrite) a newer one, and a burst of calls costs
// at most two loads. Returns a promise of the run that will reflect this call.
function serialized(load) {
  let running = null, again = null;
  const run = () => {
    running = Promise.resolve().then(load).finally(() => { running = null; });
    return running;
  };
  return () => {
    if (!running) return run();
    if (!again) again = running.catch(() => {}).then(() => { again = null; return run(); });
    return again;
  };
}

// The task diagram of the leader's tablet (the paper's Figs. AllStart/AllEnd): the arena seen
// from above with the coloured walls as bars on three edges (green +X, orange +Y, purple -X),
// the floor tape of the task, and the board at one pose (its leader end marked).
const ARENA = { x: 4.9, y: 5.1 };
const BOARD = { length: 1.22, width: 0.59 };
function taskDiagram(trial, which) {
  const W = 400, H = 416, pad = 18;
  const scale = (W - 2 * pad) / ARENA.y;
  // Screen: up is +X (towards the green wall, ahead of the leader), left is +Y (orange).
  const px = (x, y) => [W / 2 - y * scale, H / 2 - x * scale];
  const svg = s("svg", { viewBox: `0 0 ${W} ${H}`, role: "img", "aria-label": `${which} pose` });
  svg.append(s("rect", { x: pad, y: pad, width: W - 2 * pad, height: H - 2 * pad, fill: "#fff", stroke: "#999" }));
  svg.append(s("rect", { x: pad, y: 2, width: W - 2 * pad, height: 12, fill: "#3caa5a", class: "wall-green" }));
  svg.append(s("rect", { x: 2, y: pad, width: 12, height: H - 2 * pad, fill: "#f08c28", class: "wall-orange" }));
  svg.append(s("rect", { x: pad, y: H - 14, width: W - 2 * pad, height: 12, fill: "#8c50b4", class: "wall-purple" }));
  const tape = (pose, colour) => {
    const [x, y, th] = pose;
    const c = Math.cos(th), sn = Math.sin(th);
    const a = px(x - c * 0.7, y - sn * 0.7), b = px(x + c * 0.7, y + sn * 0.7);
    svg.append(s("line", { x1: a[0], y1: a[1], x2: b[0], y2: b[1], stroke: colour, "stroke-width": 4, "stroke-dasharray": "8 5" }));
  };
  tape(trial.start, "#f08c28");
  tape(trial.goal, "#3caa5a");
  const pose = which === "start" ? trial.start : trial.goal;
  const [x, y, th] = pose;
  const c = Math.cos(th), sn = Math.sin(th), hl = BOARD.length / 2, hw = BOARD.width / 2;
  const corners = [[hl, hw], [-hl, hw], [-hl, -hw], [hl, -hw]].map(([bx, by]) => px(x + c * bx - sn * by, y + sn * bx + c * by));
  svg.append(s("polygon", { points: corners.map((p) => p.join(",")).join(" "), fill: "#c2996b", stroke: "#6d4c2f", "stroke-width": 2, class: "board" }));
  const lead = px(x - c * hl * 0.82, y - sn * hl * 0.82);
  svg.append(s("circle", { cx: lead[0], cy: lead[1], r: 9, fill: "#1f5fa8" }));
  svg.append(s("text", { x: lead[0], y: lead[1] + 26, "text-anchor": "middle", "font-size": 15, fill: "#1f5fa8" }, "you"));
  if (which === "end") {
    const [sx, sy] = px(trial.start[0], trial.start[1]), [gx, gy] = px(trial.goal[0], trial.goal[1]);
    if (Math.hypot(gx - sx, gy - sy) > 5) svg.append(s("line", { x1: sx, y1: sy, x2: gx, y2: gy, stroke: "#1d2328", "stroke-width": 3, "marker-end": "url(#arrow)" }));
    else {
      const turn = trial.goal[2] - trial.start[2];
      svg.append(s("text", { x: gx, y: gy - 50, "text-anchor": "middle", "font-size": 34 }, turn > 0 ? "⟲" : "⟳"));
    }
    svg.prepend(s("defs", {}, s("marker", { id: "arrow", viewBox: "0 0 10 10", refX: 8, refY: 5, markerWidth: 6, markerHeight: 6, orient: "auto-start-reverse" }, s("path", { d: "M 0 0 L 10 5 L 0 10 z", fill: "#1d2328" }))));
  }
  return svg;
}

function tokenFromPath() {
  const parts = location.pathname.split("/").filter(Boolean);
  return parts[0] === "p" ? parts[1] : null;
}
