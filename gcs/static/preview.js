// Show preview: the sampled trajectory from GET /shows/{id}/preview, interpolated at any
// show time; the timeline (scrub, play) and the admission findings (click to jump).

// The show frame's x axis is `heading_deg` clockwise from true north, y 90° clockwise
// from x, z up (shared/frames.py). The views draw east-north-up, so every show-frame
// position crosses this once: (x, y) → (east, north).
export class ShowAxes {
  constructor(headingDeg = 0) {
    const h = ((Number(headingDeg) || 0) * Math.PI) / 180;
    this.headingDeg = Number(headingDeg) || 0;
    this.c = Math.cos(h);
    this.s = Math.sin(h);
  }

  // show-frame [x, y, z] at p[i..] → ENU at out[o..]
  toEnu(p, i, out, o) {
    const x = p[i], y = p[i + 1];
    out[o] = x * this.s + y * this.c; // east
    out[o + 1] = x * this.c - y * this.s; // north
    out[o + 2] = p[i + 2];
  }
}

export class PreviewData {
  // p: {show_id, t: [F], pos: [F][N][3] (show frame), colors: [F][N][3]}; positions are
  // kept east-north-up (through `axes`, the show's heading)
  constructor(p, axes = new ShowAxes(0)) {
    this.showId = p.show_id;
    this.axes = axes;
    this.t = Float64Array.from(p.t);
    this.frames = this.t.length;
    this.n = this.frames ? p.pos[0].length : 0;
    this.duration = this.frames ? this.t[this.frames - 1] : 0;
    const n = this.n;
    this.pos = new Float32Array(this.frames * n * 3);
    this.rgb = new Uint8Array(this.frames * n * 3);
    for (let f = 0; f < this.frames; f++) {
      const pf = p.pos[f], cf = p.colors[f];
      for (let i = 0; i < n; i++) {
        const o = (f * n + i) * 3;
        axes.toEnu(pf[i], 0, this.pos, o);
        this.rgb[o] = cf[i][0]; this.rgb[o + 1] = cf[i][1]; this.rgb[o + 2] = cf[i][2];
      }
    }
  }

  // The samples around show time t (clamped to the show): [f0, f1, a], t = t[f0] + a·(t[f1] − t[f0]).
  _bracket(t) {
    const F = this.frames;
    const tc = Math.max(0, Math.min(this.duration, t));
    let f = Math.min(F - 2, Math.max(0, Math.floor((tc / (this.duration || 1)) * (F - 1))));
    while (f > 0 && this.t[f] > tc) f--;
    while (f < F - 2 && this.t[f + 1] < tc) f++;
    const f1 = Math.min(F - 1, f + 1);
    const span = this.t[f1] - this.t[f];
    return [f, f1, span > 0 ? Math.max(0, Math.min(1, (tc - this.t[f]) / span)) : 0];
  }

  // Planned ENU position [m] of drone i (0-based) at show time t [s] into out[o..] (false: no samples).
  sampleOne(t, i, out, o) {
    if (!this.frames) return false;
    const [f, f1, a] = this._bracket(t);
    const o0 = (f * this.n + i) * 3, o1 = (f1 * this.n + i) * 3;
    for (let k = 0; k < 3; k++) out[o + k] = this.pos[o0 + k] + (this.pos[o1 + k] - this.pos[o0 + k]) * a;
    return true;
  }

  // Positions (linear between samples) and colours (nearest earlier sample) at show time t.
  sample(t, outPos, outRgb) {
    const n = this.n, F = this.frames;
    if (!F) return;
    const [f, f1, a] = this._bracket(t);
    const o0 = f * n * 3, o1 = f1 * n * 3;
    const c0 = (a > 0.999 ? o1 : o0);
    for (let k = 0; k < n * 3; k++) {
      outPos[k] = this.pos[o0 + k] + (this.pos[o1 + k] - this.pos[o0 + k]) * a;
      if (outRgb) outRgb[k] = this.rgb[c0 + k];
    }
  }
}

const fmtT = (t) => {
  if (t == null || Number.isNaN(t)) return "—";
  const m = Math.floor(t / 60), s = t - m * 60;
  return `${m}:${s.toFixed(1).padStart(4, "0")}`;
};
export { fmtT };

export class Timeline {
  constructor({ range, play, label, live }) {
    this.range = range;
    this.playBtn = play;
    this.label = label;
    this.liveBtn = live;
    this.duration = 0;
    this.t = 0;
    this.playing = false;
    this.onScrub = () => {};
    this.onLive = () => {};
    this._last = 0;
    range.addEventListener("input", () => {
      this.t = (Number(range.value) / 1000) * this.duration;
      this.onScrub(this.t);
    });
    play.addEventListener("click", () => this.setPlaying(!this.playing));
    live.addEventListener("click", () => { this.setPlaying(false); this.onLive(); });
  }

  setDuration(d) {
    this.duration = d;
    this.range.disabled = !(d > 0);
    this.playBtn.disabled = !(d > 0);
  }

  setPlaying(on) {
    this.playing = on && this.duration > 0;
    this.playBtn.textContent = this.playing ? "Pause" : "Play";
    this.playBtn.setAttribute("aria-pressed", String(this.playing));
    if (this.playing) {
      if (this.t >= this.duration) this.t = 0;
      this.onScrub(this.t);
    }
  }

  jump(t) { this.t = Math.max(0, Math.min(this.duration, t)); this.onScrub(this.t); }

  // Advance while playing; returns the time to show.
  tick(nowMs) {
    const dt = this._last ? (nowMs - this._last) / 1000 : 0;
    this._last = nowMs;
    if (this.playing) {
      this.t += dt;
      if (this.t >= this.duration) { this.t = this.duration; this.setPlaying(false); }
    }
    return this.t;
  }

  show(t, duration, mode) {
    const v = duration > 0 ? Math.round((t / duration) * 1000) : 0;
    if (Number(this.range.value) !== v && document.activeElement !== this.range) this.range.value = String(v);
    const txt = `${mode} ${fmtT(t)} / ${fmtT(duration)}`;
    if (this.label.textContent !== txt) this.label.textContent = txt;
  }
}

// Findings: [{severity, rule, message, field, drones, t, value, limit}] → a list; a click on
// one with a time jumps the timeline there and highlights its drones.
export function renderFindings(list, findings, onJump) {
  list.replaceChildren();
  if (!findings.length) {
    const li = document.createElement("li");
    li.className = "muted";
    li.textContent = "No findings.";
    list.appendChild(li);
    return;
  }
  for (const f of findings) {
    const li = document.createElement("li");
    const sev = f.severity === "error" ? "error" : "warning";
    li.className = `finding ${sev}`;
    const btn = document.createElement("button");
    btn.type = "button";
    btn.className = "finding-btn";
    const drones = f.drones && f.drones.length ? ` drones ${f.drones.slice(0, 12).join(", ")}${f.drones.length > 12 ? " …" : ""}` : "";
    const at = f.t != null ? ` at ${fmtT(f.t)}` : "";
    const where = f.field ? ` [${f.field}]` : "";
    btn.textContent = `${sev === "error" ? "■ error" : "▲ warning"} ${f.rule || ""}${at}${drones}${where}: ${f.message || ""}`;
    btn.disabled = !onJump || (f.t == null && !(f.drones && f.drones.length));
    if (onJump) btn.addEventListener("click", () => onJump(f));
    li.appendChild(btn);
    list.appendChild(li);
  }
}
