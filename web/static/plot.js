// A scrolling strip chart on a canvas: the last `window_s` seconds of a few series, with
// horizontal threshold lines (EVIC's tau_z and tau_x thresholds). Draws once per animation frame.
"use strict";
class StripChart {
  constructor(canvas, { series, window_s = 10, thresholds = [], unit = "" }) {
    this.canvas = canvas; this.series = series; this.window = window_s; this.thresholds = thresholds; this.unit = unit;
    this.t = []; this.values = series.map(() => []); this.pending = false;
    canvas.dataset.samples = "0";  // samples received since the trial started (shown nowhere; read by tests)
  }
  clear() { this.t = []; this.values = this.series.map(() => []); this.canvas.dataset.samples = "0"; this.request(); }
  push(t, values) {
    if (this.t.length && t < this.t[this.t.length - 1]) this.clear();
    this.t.push(t);
    this.canvas.dataset.samples = String(Number(this.canvas.dataset.samples || 0) + 1);
    values.forEach((v, i) => this.values[i].push(v));
    while (this.t.length > 2 && this.t[0] < t - this.window) { this.t.shift(); this.values.forEach((a) => a.shift()); }
    this.request();
  }
  setThresholds(thresholds) { this.thresholds = thresholds; this.request(); }
  request() { if (!this.pending) { this.pending = true; requestAnimationFrame(() => { this.pending = false; this.draw(); }); } }
  draw() {
    const c = this.canvas, dpr = window.devicePixelRatio || 1;
    const w = c.clientWidth, hgt = c.clientHeight;
    if (c.width !== Math.round(w * dpr)) { c.width = Math.round(w * dpr); c.height = Math.round(hgt * dpr); }
    const g = c.getContext("2d");
    g.setTransform(dpr, 0, 0, dpr, 0, 0);
    g.clearRect(0, 0, w, hgt);
    let span = 0.1;
    for (const th of this.thresholds) span = Math.max(span, Math.abs(th.value) * 1.4);
    for (const arr of this.values) for (const v of arr) if (Number.isFinite(v)) span = Math.max(span, Math.abs(v) * 1.1);
    const left = 44, right = w - 6, top = 6, bottom = hgt - 16;
    const tEnd = this.t.length ? this.t[this.t.length - 1] : this.window, tStart = tEnd - this.window;
    const X = (t) => left + ((t - tStart) / this.window) * (right - left);
    const Y = (v) => top + (1 - (v + span) / (2 * span)) * (bottom - top);
    g.font = "11px system-ui, sans-serif"; g.fillStyle = "#5b6670"; g.strokeStyle = "#e3e8ee"; g.lineWidth = 1;
    for (const v of [-span, 0, span]) { g.beginPath(); g.moveTo(left, Y(v)); g.lineTo(right, Y(v)); g.stroke(); g.fillText(v.toFixed(2), 2, Y(v) + 4); }
    g.fillText(`${this.unit}  t = ${tEnd.toFixed(1)} s`, left + 4, hgt - 3);
    for (const th of this.thresholds) {
      g.save(); g.setLineDash([5, 4]); g.strokeStyle = th.color; g.lineWidth = 1.2;
      for (const v of [th.value, -th.value]) { g.beginPath(); g.moveTo(left, Y(v)); g.lineTo(right, Y(v)); g.stroke(); }
      g.restore();
    }
    this.series.forEach((sr, i) => {
      const arr = this.values[i];
      g.strokeStyle = sr.color; g.lineWidth = 1.8; g.beginPath();
      let started = false;
      for (let k = 0; k < arr.length; k++) {
        if (!Number.isFinite(arr[k])) continue;
        const x = X(this.t[k]), y = Y(arr[k]);
        if (started) g.lineTo(x, y); else { g.moveTo(x, y); started = true; }
      }
      g.stroke();
    });
  }
}

// A bar chart of mean +- std per group (the results tables' plot).
function barChart(canvas, groups) {
  const dpr = window.devicePixelRatio || 1, w = canvas.clientWidth, hgt = canvas.clientHeight;
  canvas.width = Math.round(w * dpr); canvas.height = Math.round(hgt * dpr);
  const g = canvas.getContext("2d");
  g.setTransform(dpr, 0, 0, dpr, 0, 0);
  g.clearRect(0, 0, w, hgt);
  const max = Math.max(1e-9, ...groups.map((x) => (x.mean || 0) + (x.std || 0)));
  const left = 40, bottom = hgt - 34, top = 8, bw = (w - left - 10) / Math.max(1, groups.length);
  g.font = "11px system-ui, sans-serif"; g.fillStyle = "#5b6670";
  g.fillText(max.toFixed(1), 2, top + 8); g.fillText("0", 2, bottom);
  groups.forEach((x, i) => {
    const x0 = left + i * bw + bw * 0.2, width = bw * 0.6;
    if (x.mean === null || x.mean === undefined) return;
    const y = bottom - (x.mean / max) * (bottom - top);
    g.fillStyle = x.color || "#1f5fa8"; g.fillRect(x0, y, width, bottom - y);
    if (x.std) {
      const yt = bottom - ((x.mean + x.std) / max) * (bottom - top), yb = bottom - (Math.max(0, x.mean - x.std) / max) * (bottom - top);
      g.strokeStyle = "#1d2328"; g.beginPath(); g.moveTo(x0 + width / 2, yt); g.lineTo(x0 + width / 2, yb); g.stroke();
    }
    g.fillStyle = "#1d2328"; g.textAlign = "center";
    g.fillText(x.name, x0 + width / 2, bottom + 14); g.fillText(`n=${x.n}`, x0 + width / 2, bottom + 27);
    g.textAlign = "left";
  });
}
