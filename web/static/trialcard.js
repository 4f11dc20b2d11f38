// A trial after it ended: its card (status and why, the paper's numbers, the controller's modes,
// the board's path against its minimum-jerk reference) and its replay (play, pause, scrub,
// speed), which drives the runner's torque and twist plots and a top view of the board in step.
"use strict";

// Algorithm 1's modes (EVIC), the simulated follower's, and any other controller's (purple).
const MODE_COLOURS = { stop: "#9aa5b1", hold: "#9aa5b1", translate: "#1f5fa8", rotate: "#f08c28", left_translation: "#1f5fa8", right_translation: "#6aa0e0", left_rotation: "#b42318", right_rotation: "#f08c28" };
function modeColour(mode) { return MODE_COLOURS[mode] || MODE_COLOURS[String(mode).split(":")[0]] || "#8c50b4"; }

// What ended an attempt, in words (a hover tooltip is not enough for the operator).
function outcomeWords(a) {
  if (a.state === "running") return "running";
  if (a.state === "completed") return "completed";
  if (a.state === "invalid") return "invalid";
  return a.outcome === "timeout" ? "timed out" : a.outcome === "stopped" ? "stopped by the operator" : "aborted";
}

// The task's coordinate (y or theta_z) over time, and its MJ reference dashed; a cursor at `at`.
function pathPlot(canvas, view, at = null) {
  const dpr = window.devicePixelRatio || 1, w = canvas.clientWidth || 300, hgt = canvas.clientHeight || 150;
  canvas.width = Math.round(w * dpr); canvas.height = Math.round(hgt * dpr);
  const g = canvas.getContext("2d");
  g.setTransform(dpr, 0, 0, dpr, 0, 0);
  g.clearRect(0, 0, w, hgt);
  const t = view.t_s, ys = [...view.main, ...view.mj_reference].filter((v) => v !== null && Number.isFinite(v));
  if (!t.length || !ys.length) return;
  let lo = Math.min(...ys), hi = Math.max(...ys);
  if (hi - lo < 1e-6) { lo -= 0.5; hi += 0.5; }
  const pad = 0.08 * (hi - lo); lo -= pad; hi += pad;
  const left = 46, right = w - 8, top = 8, bottom = hgt - 18, t1 = t[t.length - 1] || 1;
  const X = (x) => left + (x / t1) * (right - left), Y = (v) => top + (1 - (v - lo) / (hi - lo)) * (bottom - top);
  g.font = "11px system-ui, sans-serif"; g.fillStyle = "#5b6670"; g.strokeStyle = "#e3e8ee";
  for (const v of [lo, (lo + hi) / 2, hi]) { g.beginPath(); g.moveTo(left, Y(v)); g.lineTo(right, Y(v)); g.stroke(); g.fillText(v.toFixed(2), 2, Y(v) + 4); }
  g.fillText(`${view.task === "rotation" ? "θz (rad)" : "y (m)"} · t (s) 0–${t1.toFixed(1)}`, left + 4, hgt - 4);
  if (view.window_s) {
    g.fillStyle = "rgba(31, 95, 168, 0.07)";
    g.fillRect(X(view.window_s[0]), top, X(view.window_s[1]) - X(view.window_s[0]), bottom - top);
  }
  const line = (values, colour, dash) => {
    g.save(); g.setLineDash(dash); g.strokeStyle = colour; g.lineWidth = 2; g.beginPath();
    let on = false;
    values.forEach((v, i) => { if (v === null) { on = false; return; } if (on) g.lineTo(X(t[i]), Y(v)); else { g.moveTo(X(t[i]), Y(v)); on = true; } });
    g.stroke(); g.restore();
  };
  line(view.mj_reference, "#5b6670", [6, 4]);
  line(view.main, "#b42318", []);
  if (at !== null) { g.strokeStyle = "#1d2328"; g.beginPath(); g.moveTo(X(at), top); g.lineTo(X(at), bottom); g.stroke(); }
}

// The controller's (or the simulated follower's) modes over the trial, as coloured segments.
function modeBar(view) {
  const bar = h("div", { class: "modebar", id: "mode-timeline" });
  // One segment per change of mode (a mode repeated is the same segment).
  const changes = view.modes.filter((m, i, all) => !String(m.mode).startsWith("end:") && (i === 0 || m.mode !== all[i - 1].mode));
  const t1 = view.t_s.length ? view.t_s[view.t_s.length - 1] : 1;
  if (!changes.length) { bar.append(h("span", { class: "muted" }, "no mode changes recorded")); return bar; }
  changes.forEach((m, i) => {
    const end = i + 1 < changes.length ? changes[i + 1].t_s : t1;
    const seg = h("span", { class: "seg", title: `${m.mode} from ${m.t_s.toFixed(2)} s`, dataset: { mode: m.mode } }, end - m.t_s > 0.08 * t1 ? m.mode : "");
    seg.style.width = `${Math.max(0.5, (100 * Math.max(0, end - Math.max(0, m.t_s))) / t1)}%`;
    seg.style.background = modeColour(m.mode);
    bar.append(seg);
  });
  return bar;
}

// The board seen from above at one time of the replay, with the task's start and goal tape.
function topView(canvas, view, i) {
  const dpr = window.devicePixelRatio || 1, w = canvas.clientWidth || 240, hgt = canvas.clientHeight || 240;
  canvas.width = Math.round(w * dpr); canvas.height = Math.round(hgt * dpr);
  const g = canvas.getContext("2d");
  g.setTransform(dpr, 0, 0, dpr, 0, 0);
  g.clearRect(0, 0, w, hgt);
  const xs = [...view.x_m, ...(view.start ? [view.start[0]] : []), ...(view.goal ? [view.goal[0]] : [])];
  const ys = [...view.y_m, ...(view.start ? [view.start[1]] : []), ...(view.goal ? [view.goal[1]] : [])];
  const cx = (Math.min(...xs) + Math.max(...xs)) / 2, cy = (Math.min(...ys) + Math.max(...ys)) / 2;
  const span = Math.max(1.8, Math.max(...xs) - Math.min(...xs) + 1.4, Math.max(...ys) - Math.min(...ys) + 1.4);
  const scale = Math.min(w, hgt) / span;
  const P = (x, y) => [w / 2 - (y - cy) * scale, hgt / 2 - (x - cx) * scale];  // up is +X, left is +Y
  const tape = (pose, colour) => {
    if (!pose) return;
    const c = Math.cos(pose[2]), s = Math.sin(pose[2]);
    const a = P(pose[0] - c * 0.7, pose[1] - s * 0.7), b = P(pose[0] + c * 0.7, pose[1] + s * 0.7);
    g.save(); g.setLineDash([8, 5]); g.strokeStyle = colour; g.lineWidth = 3; g.beginPath(); g.moveTo(...a); g.lineTo(...b); g.stroke(); g.restore();
  };
  tape(view.start, "#f08c28");
  tape(view.goal, "#3caa5a");
  g.strokeStyle = "rgba(180, 35, 24, 0.5)"; g.lineWidth = 1.5; g.beginPath();
  for (let k = 0; k <= i; k++) { const p = P(view.x_m[k], view.y_m[k]); if (k) g.lineTo(...p); else g.moveTo(...p); }
  g.stroke();
  const x = view.x_m[i], y = view.y_m[i], th = view.yaw_rad[i], c = Math.cos(th), s = Math.sin(th), hl = 0.61, hw = 0.295;
  const corners = [[hl, hw], [-hl, hw], [-hl, -hw], [hl, -hw]].map(([bx, by]) => P(x + c * bx - s * by, y + s * bx + c * by));
  g.fillStyle = "#c2996b"; g.strokeStyle = "#6d4c2f"; g.lineWidth = 2; g.beginPath();
  corners.forEach((p, k) => (k ? g.lineTo(...p) : g.moveTo(...p))); g.closePath(); g.fill(); g.stroke();
  const lead = P(x - c * hl * 0.85, y - s * hl * 0.85), robot = P(x + c * hl * 0.85, y + s * hl * 0.85);
  g.fillStyle = "#1f5fa8"; g.beginPath(); g.arc(...lead, 7, 0, 2 * Math.PI); g.fill();
  g.fillStyle = "#1d2328"; g.beginPath(); g.arc(...robot, 7, 0, 2 * Math.PI); g.fill();
}

// Replay of a recorded trial: a clock over the series' time, driving `onFrame(index, t)`.
class Replay {
  constructor(view, onFrame) {
    this.view = view; this.onFrame = onFrame; this.speed = 1; this.t = 0; this.playing = false; this.last = null;
    this.end = view.t_s.length ? view.t_s[view.t_s.length - 1] : 0;
  }
  index(t) {
    const ts = this.view.t_s;
    let lo = 0, hi = ts.length - 1;
    while (lo < hi) { const mid = (lo + hi + 1) >> 1; if (ts[mid] <= t) lo = mid; else hi = mid - 1; }
    return lo;
  }
  seek(t) { this.t = Math.min(Math.max(0, t), this.end); this.onFrame(this.index(this.t), this.t); }
  play() {
    if (this.t >= this.end) this.t = 0;
    this.playing = true; this.last = null;
    const step = (now) => {
      if (!this.playing) return;
      if (this.last !== null) this.t = Math.min(this.end, this.t + ((now - this.last) / 1000) * this.speed);
      this.last = now;
      this.onFrame(this.index(this.t), this.t);
      if (this.t >= this.end) { this.playing = false; if (this.onEnd) this.onEnd(); return; }
      requestAnimationFrame(step);
    };
    requestAnimationFrame(step);
  }
  pause() { this.playing = false; }
}
