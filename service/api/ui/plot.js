// Scrolling time plots on <canvas> for the wrench console: lines, a shaded band, axes with their units.
// No library: a strip chart is a few dozen lines, and the page must work without the network.
"use strict";

(function () {
  function niceStep(span, target) {
    const raw = span / Math.max(1, target);
    const mag = Math.pow(10, Math.floor(Math.log10(raw)));
    const norm = raw / mag;
    return (norm < 1.5 ? 1 : norm < 3 ? 2 : norm < 7 ? 5 : 10) * mag;
  }

  function ticks(lo, hi, target) {
    const step = niceStep(hi - lo, target);
    const out = [];
    for (let v = Math.ceil(lo / step) * step; v <= hi + step * 1e-9; v += step) out.push(Math.abs(v) < step * 1e-9 ? 0 : v);
    return out;
  }

  function fmt(v) {
    const a = Math.abs(v);
    if (a === 0) return "0";
    if (a >= 1000 || a < 0.01) return v.toExponential(1);
    return (+v.toPrecision(3)).toString();
  }

  function css(name, fallback) {
    const v = getComputedStyle(document.documentElement).getPropertyValue(name).trim();
    return v || fallback;
  }

  // opts: {title, xLabel, yLabel (with its unit), series: [{name, color (CSS variable), dash}], windowS, minSpan}
  class StripChart {
    constructor(canvas, opts) {
      this.canvas = canvas;
      this.opts = Object.assign({xLabel: "time (s)", windowS: 10, minSpan: 1}, opts);
      this.t = [];
      this.ys = this.opts.series.map(() => []);
      this.lo = [];
      this.hi = [];
      canvas.setAttribute("role", "img");
      this.describe();
    }

    describe() {
      const o = this.opts;
      this.canvas.setAttribute("aria-label", `${o.title}: ${o.series.map((s) => s.name).join(", ")}; ` +
        `y ${o.yLabel}, x ${o.xLabel}`);
    }

    // t: seconds; ys: one array per series (null = no value); lo/hi: the band (null = none)
    setData(t, ys, lo, hi) {
      this.t = t; this.ys = ys; this.lo = lo || []; this.hi = hi || [];
      this.draw();
    }

    draw() {
      const c = this.canvas, o = this.opts;
      const dpr = window.devicePixelRatio || 1;
      const w = Math.max(200, c.clientWidth), h = Math.max(120, c.clientHeight);
      if (c.width !== Math.round(w * dpr) || c.height !== Math.round(h * dpr)) {
        c.width = Math.round(w * dpr); c.height = Math.round(h * dpr);
      }
      const g = c.getContext("2d");
      g.setTransform(dpr, 0, 0, dpr, 0, 0);
      const fg = css("--fg", "#222"), muted = css("--muted", "#777"), grid = css("--grid", "#ddd");
      g.clearRect(0, 0, w, h);
      g.font = "12px system-ui, sans-serif";
      const L = 58, R = 10, T = 36, B = 34;
      const pw = w - L - R, ph = h - T - B;
      const tEnd = this.t.length ? this.t[this.t.length - 1] : o.windowS;
      const t0 = Math.max(0, tEnd - o.windowS), t1 = Math.max(tEnd, o.windowS);
      let lo = Infinity, hi = -Infinity;
      const seen = (v) => { if (v !== null && v !== undefined && isFinite(v)) { lo = Math.min(lo, v); hi = Math.max(hi, v); } };
      for (let i = 0; i < this.t.length; i++) {
        if (this.t[i] < t0) continue;
        this.ys.forEach((y) => seen(y[i]));
        seen(this.lo[i]); seen(this.hi[i]);
      }
      if (!isFinite(lo)) { lo = -o.minSpan / 2; hi = o.minSpan / 2; }
      if (hi - lo < o.minSpan) { const m = (hi + lo) / 2; lo = m - o.minSpan / 2; hi = m + o.minSpan / 2; }
      const pad = 0.08 * (hi - lo); lo -= pad; hi += pad;
      const X = (t) => L + (t - t0) / (t1 - t0) * pw;
      const Y = (v) => T + (hi - v) / (hi - lo) * ph;
      // grid and tick labels
      g.strokeStyle = grid; g.fillStyle = muted; g.lineWidth = 1;
      g.textAlign = "right"; g.textBaseline = "middle";
      for (const v of ticks(lo, hi, Math.max(2, Math.floor(ph / 28)))) {
        g.beginPath(); g.moveTo(L, Y(v)); g.lineTo(L + pw, Y(v)); g.stroke();
        g.fillText(fmt(v), L - 6, Y(v));
      }
      g.textAlign = "center"; g.textBaseline = "top";
      for (const t of ticks(t0, t1, Math.max(2, Math.floor(pw / 70)))) {
        g.beginPath(); g.moveTo(X(t), T); g.lineTo(X(t), T + ph); g.stroke();
        g.fillText(fmt(t), X(t), T + ph + 4);
      }
      g.strokeStyle = muted; g.strokeRect(L, T, pw, ph);
      // labels: the title carries the frame, the axes their units
      g.fillStyle = fg; g.textAlign = "left"; g.textBaseline = "alphabetic";
      g.font = "600 12px system-ui, sans-serif";
      g.fillText(o.title, L, 15);
      g.font = "12px system-ui, sans-serif"; g.fillStyle = muted;
      g.textAlign = "center"; g.fillText(o.xLabel, L + pw / 2, h - 4);
      g.save(); g.translate(12, T + ph / 2); g.rotate(-Math.PI / 2); g.fillText(o.yLabel, 0, 0); g.restore();
      g.save(); g.beginPath(); g.rect(L, T, pw, ph); g.clip();
      // band: one polygon per run of samples that have it
      if (this.lo.length) {
        g.fillStyle = css("--band", "rgba(60,120,220,0.2)");
        let run = [];
        const flush = () => {
          if (run.length > 1) {
            g.beginPath();
            run.forEach((i, k) => (k ? g.lineTo(X(this.t[i]), Y(this.hi[i])) : g.moveTo(X(this.t[i]), Y(this.hi[i]))));
            for (let k = run.length - 1; k >= 0; k--) g.lineTo(X(this.t[run[k]]), Y(this.lo[run[k]]));
            g.closePath(); g.fill();
          }
          run = [];
        };
        for (let i = 0; i < this.t.length; i++) {
          if (this.t[i] >= t0 - 1 && this.lo[i] !== null && this.hi[i] !== null && isFinite(this.lo[i])) run.push(i);
          else flush();
        }
        flush();
      }
      this.ys.forEach((y, s) => {
        const sp = o.series[s];
        g.strokeStyle = css(sp.color, "#36c"); g.lineWidth = sp.width || 1.6;
        g.setLineDash(sp.dash || []);
        g.beginPath();
        let pen = false;
        for (let i = 0; i < this.t.length; i++) {
          const v = y[i];
          if (v === null || v === undefined || !isFinite(v) || this.t[i] < t0 - 1) { pen = false; continue; }
          if (pen) g.lineTo(X(this.t[i]), Y(v)); else { g.moveTo(X(this.t[i]), Y(v)); pen = true; }
        }
        g.stroke();
      });
      g.setLineDash([]);
      g.restore();
      // legend
      let lx = L + pw;
      g.textAlign = "right"; g.textBaseline = "alphabetic";
      for (let s = o.series.length - 1; s >= 0; s--) {
        const sp = o.series[s];
        g.fillStyle = fg; g.fillText(sp.name, lx, 30);
        lx -= g.measureText(sp.name).width + 4;
        g.strokeStyle = css(sp.color, "#36c"); g.setLineDash(sp.dash || []); g.lineWidth = 2;
        g.beginPath(); g.moveTo(lx - 14, 26); g.lineTo(lx, 26); g.stroke(); g.setLineDash([]);
        lx -= 24;
      }
    }
  }

  window.WrenchPlot = {StripChart};
})();
