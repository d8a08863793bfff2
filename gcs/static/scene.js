// Canvas drawing of the swarm: a perspective view from the audience side (orbit with
// the mouse, zoom with the wheel) and an orthographic top view. Positions are show-frame
// ENU metres (x east, y north, z up). Canvas 2D, batched by colour: 1000 drones in ~1 ms.

const FOV = (50 * Math.PI) / 180;

export class Camera {
  constructor() {
    this.az = 0; // rad; 0 = the audience stands south, looking north
    this.el = 0.18; // rad above the horizon
    this.dist = 80; // m from the target
    this.target = [0, 0, 10];
    this.fitted = false;
    this.fitAspect = 0; // width / height of the view the last fit was for
  }

  // Frame the bounds' sphere in the view: FOV is vertical, so a view narrower than it is
  // tall (a half-screen window, a phone) fits the narrower horizontal angle.
  fit(bounds, aspect = 1.6) {
    const [x0, y0, z0, x1, y1, z1] = bounds;
    this.target = [(x0 + x1) / 2, (y0 + y1) / 2, (z0 + z1) / 2];
    const r = Math.max(5, Math.hypot(x1 - x0, y1 - y0, z1 - z0) / 2);
    const half = Math.min(Math.tan(FOV / 2), Math.tan(FOV / 2) * aspect);
    this.dist = (r / half) * 1.25;
    this.fitted = true;
    this.fitAspect = aspect;
  }

  // Face the audience to the show: look perpendicular to the principal horizontal axis
  // of the positions (flat xyz), from the side of -y (or +x when the axis runs north).
  faceShow(pos) {
    let n = 0, mx = 0, my = 0;
    for (let i = 0; i + 2 < pos.length; i += 3) { if (!Number.isNaN(pos[i])) { mx += pos[i]; my += pos[i + 1]; n++; } }
    if (n < 3) return;
    mx /= n; my /= n;
    let sxx = 0, syy = 0, sxy = 0;
    for (let i = 0; i + 2 < pos.length; i += 3) {
      if (Number.isNaN(pos[i])) continue;
      const dx = pos[i] - mx, dy = pos[i + 1] - my;
      sxx += dx * dx; syy += dy * dy; sxy += dx * dy;
    }
    const axis = 0.5 * Math.atan2(2 * sxy, sxx - syy); // angle of the principal axis from +x
    let az = -axis; // forward perpendicular to the axis
    if (Math.cos(az) < -1e-6) az += Math.PI;
    this.az = az;
  }

  // Camera position and orthonormal basis (right, up, forward).
  basis() {
    const ce = Math.cos(this.el);
    const f = [Math.sin(this.az) * ce, Math.cos(this.az) * ce, -Math.sin(this.el)];
    const rl = Math.hypot(f[1], f[0]) || 1;
    const r = [f[1] / rl, -f[0] / rl, 0];
    const u = [r[1] * f[2] - r[2] * f[1], r[2] * f[0] - r[0] * f[2], r[0] * f[1] - r[1] * f[0]];
    const t = this.target;
    const c = [t[0] - f[0] * this.dist, t[1] - f[1] * this.dist, t[2] - f[2] * this.dist];
    return { c, r, u, f };
  }
}

// Axis-aligned bounds [x0, y0, z0, x1, y1, z1] of flat xyz arrays (NaN entries skipped).
export function bounds(...arrays) {
  const b = [Infinity, Infinity, Infinity, -Infinity, -Infinity, -Infinity];
  for (const a of arrays) {
    if (!a) continue;
    for (let i = 0; i + 2 < a.length; i += 3) {
      const x = a[i], y = a[i + 1], z = a[i + 2];
      if (Number.isNaN(x)) continue;
      if (x < b[0]) b[0] = x; if (x > b[3]) b[3] = x;
      if (y < b[1]) b[1] = y; if (y > b[4]) b[4] = y;
      if (z < b[2]) b[2] = z; if (z > b[5]) b[5] = z;
    }
  }
  if (!Number.isFinite(b[0])) return [-10, -10, 0, 10, 10, 20];
  b[2] = Math.min(b[2], 0);
  return b;
}

function sizeCanvas(canvas) {
  const dpr = window.devicePixelRatio || 1;
  const w = Math.max(1, Math.round(canvas.clientWidth * dpr));
  const h = Math.max(1, Math.round(canvas.clientHeight * dpr));
  if (canvas.width !== w || canvas.height !== h) {
    canvas.width = w;
    canvas.height = h;
  }
  return dpr;
}

// Group drone indices by colour key so each colour is one path and one fill.
function groupByColour(n, rgb, keep) {
  const groups = new Map();
  for (let i = 0; i < n; i++) {
    if (!keep[i]) continue;
    const key = (rgb[3 * i] << 16) | (rgb[3 * i + 1] << 8) | rgb[3 * i + 2];
    let g = groups.get(key);
    if (!g) { g = []; groups.set(key, g); }
    g.push(i);
  }
  return groups;
}

const colourCache = new Map();
function cssColour(key) {
  let s = colourCache.get(key);
  if (!s) {
    s = `rgb(${(key >> 16) & 255},${(key >> 8) & 255},${key & 255})`;
    colourCache.set(key, s);
  }
  return s;
}

// A frame to draw: n drones (xyz, rgb, sysid), m ghosts (xyz), and for each drone the
// index of its ghost (-1: none) to draw the deviation.
export class Frame {
  constructor(cap = 0) { this.alloc(cap); }

  alloc(cap) {
    this.cap = cap;
    this.n = 0;
    this.m = 0;
    this.pos = new Float32Array(cap * 3);
    this.rgb = new Uint8Array(cap * 3);
    this.sysid = new Int32Array(cap);
    this.ghost = new Float32Array(cap * 3);
    this.pair = new Int32Array(cap);
    // screen positions of the last perspective draw (CSS px) and whether each was drawn
    this.sx = new Float32Array(cap);
    this.sy = new Float32Array(cap);
    this.drawn = new Uint8Array(cap);
    this.hl = new Uint8Array(cap); // highlighted (named by a finding)
  }

  ensure(cap) { if (cap > this.cap) this.alloc(Math.max(cap, this.cap * 2)); }
}

export class PerspectiveView {
  constructor(canvas, camera) {
    this.canvas = canvas;
    this.ctx = canvas.getContext("2d", { alpha: false });
    this.camera = camera;
    this.drawnCount = 0;
    this.onInteract = () => {};
    this._bindMouse();
  }

  aspect() { return (this.canvas.clientWidth || 1) / (this.canvas.clientHeight || 1); }

  _bindMouse() {
    const cv = this.canvas;
    let drag = null;
    cv.addEventListener("pointerdown", (e) => {
      drag = { x: e.clientX, y: e.clientY };
      cv.setPointerCapture(e.pointerId);
    });
    cv.addEventListener("pointermove", (e) => {
      if (!drag) return;
      const cam = this.camera;
      cam.az += (e.clientX - drag.x) * 0.006;
      cam.el = Math.max(-0.3, Math.min(1.55, cam.el + (e.clientY - drag.y) * 0.006));
      drag = { x: e.clientX, y: e.clientY };
      this.onInteract();
    });
    const end = () => { drag = null; };
    cv.addEventListener("pointerup", end);
    cv.addEventListener("pointercancel", end);
    cv.addEventListener("wheel", (e) => {
      e.preventDefault();
      const cam = this.camera;
      cam.dist = Math.max(2, Math.min(5000, cam.dist * Math.exp(e.deltaY * 0.0015)));
      this.onInteract();
    }, { passive: false });
    cv.addEventListener("dblclick", () => { this.camera.fitted = false; this.onInteract(); });
  }

  draw(frame) {
    const dpr = sizeCanvas(this.canvas);
    const ctx = this.ctx;
    const W = this.canvas.width, H = this.canvas.height;
    ctx.setTransform(1, 0, 0, 1, 0, 0);
    ctx.fillStyle = "#06090d";
    ctx.fillRect(0, 0, W, H);
    const { c, r, u, f } = this.camera.basis();
    const focal = H / 2 / Math.tan(FOV / 2);
    const cx = W / 2, cy = H / 2;
    const proj = (x, y, z, out) => {
      const dx = x - c[0], dy = y - c[1], dz = z - c[2];
      const zc = dx * f[0] + dy * f[1] + dz * f[2];
      if (zc < 0.2) return false;
      out[0] = cx + (focal * (dx * r[0] + dy * r[1] + dz * r[2])) / zc;
      out[1] = cy - (focal * (dx * u[0] + dy * u[1] + dz * u[2])) / zc;
      out[2] = zc;
      return true;
    };
    const p = [0, 0, 0], q = [0, 0, 0];
    const depth = (x, y, z) => (x - c[0]) * f[0] + (y - c[1]) * f[1] + (z - c[2]) * f[2];
    // a world segment, clipped to the near plane, as one sub-path
    const segment = (a, b) => {
      const da = depth(a[0], a[1], a[2]) - 0.3, db = depth(b[0], b[1], b[2]) - 0.3;
      if (da < 0 && db < 0) return;
      if (da < 0 || db < 0) {
        const k = da / (da - db);
        const m = [a[0] + (b[0] - a[0]) * k, a[1] + (b[1] - a[1]) * k, a[2] + (b[2] - a[2]) * k];
        if (da < 0) a = m; else b = m;
      }
      if (proj(a[0], a[1], a[2], p) && proj(b[0], b[1], b[2], q)) { ctx.moveTo(p[0], p[1]); ctx.lineTo(q[0], q[1]); }
    };

    // ground grid (10 m) around the target
    const t = this.camera.target;
    const span = Math.max(30, Math.ceil(this.camera.dist / 10) * 10);
    const gx0 = Math.floor((t[0] - span) / 10) * 10, gy0 = Math.floor((t[1] - span) / 10) * 10;
    ctx.strokeStyle = "#1a2633";
    ctx.lineWidth = 1;
    ctx.beginPath();
    for (let k = 0; k <= (2 * span) / 10; k++) {
      const gx = gx0 + k * 10, gy = gy0 + k * 10;
      segment([gx, gy0, 0], [gx, gy0 + 2 * span, 0]);
      segment([gx0, gy, 0], [gx0 + 2 * span, gy, 0]);
    }
    ctx.stroke();

    // ghosts: planned positions, faint outlines, one path
    const rad = 0.6 * focal; // a drone drawn as a 0.6 m ball, at least 2.5 px
    if (frame.m > 0) {
      ctx.strokeStyle = "rgba(150,170,195,0.45)";
      ctx.beginPath();
      for (let j = 0; j < frame.m; j++) {
        if (!proj(frame.ghost[3 * j], frame.ghost[3 * j + 1], frame.ghost[3 * j + 2], p)) continue;
        const s = Math.max(2.5 * dpr, Math.min(14 * dpr, rad / p[2]));
        ctx.moveTo(p[0] + s, p[1]);
        ctx.arc(p[0], p[1], s, 0, 2 * Math.PI);
      }
      ctx.stroke();
    }

    // drones: project, deviation lines, then filled dots batched by colour
    const n = frame.n;
    const rads = this._rads && this._rads.length >= n ? this._rads : (this._rads = new Float32Array(Math.max(n, 16)));
    let drawn = 0;
    ctx.strokeStyle = "rgba(255,176,0,0.55)";
    ctx.beginPath();
    for (let i = 0; i < n; i++) {
      const x = frame.pos[3 * i];
      if (Number.isNaN(x) || !proj(x, frame.pos[3 * i + 1], frame.pos[3 * i + 2], p)) {
        frame.drawn[i] = 0;
        continue;
      }
      frame.drawn[i] = 1;
      drawn++;
      frame.sx[i] = p[0];
      frame.sy[i] = p[1];
      rads[i] = Math.max(2.5 * dpr, Math.min(14 * dpr, rad / p[2]));
      const g = frame.pair[i];
      if (g >= 0 && proj(frame.ghost[3 * g], frame.ghost[3 * g + 1], frame.ghost[3 * g + 2], q)) {
        const ddx = q[0] - p[0], ddy = q[1] - p[1];
        if (ddx * ddx + ddy * ddy > 9 * rads[i] * rads[i]) { ctx.moveTo(p[0], p[1]); ctx.lineTo(q[0], q[1]); }
      }
    }
    ctx.stroke();
    for (const [key, idx] of groupByColour(n, frame.rgb, frame.drawn)) {
      ctx.fillStyle = cssColour(key);
      ctx.beginPath();
      for (const i of idx) {
        ctx.moveTo(frame.sx[i] + rads[i], frame.sy[i]);
        ctx.arc(frame.sx[i], frame.sy[i], rads[i], 0, 2 * Math.PI);
      }
      ctx.fill();
    }
    ctx.strokeStyle = "#ffffff";
    ctx.lineWidth = 2 * dpr;
    ctx.beginPath();
    for (let i = 0; i < n; i++) {
      if (!frame.hl[i] || !frame.drawn[i]) continue;
      const rr = rads[i] + 4 * dpr;
      ctx.moveTo(frame.sx[i] + rr, frame.sy[i]);
      ctx.arc(frame.sx[i], frame.sy[i], rr, 0, 2 * Math.PI);
    }
    ctx.stroke();
    ctx.lineWidth = 1;
    for (let i = 0; i < n; i++) { frame.sx[i] /= dpr; frame.sy[i] /= dpr; }
    this.drawnCount = drawn;
  }
}

export class TopView {
  constructor(canvas, camera) {
    this.canvas = canvas;
    this.ctx = canvas.getContext("2d", { alpha: false });
    this.camera = camera;
    this.bounds = [-10, -10, 0, 10, 10, 20];
  }

  draw(frame) {
    const dpr = sizeCanvas(this.canvas);
    const ctx = this.ctx;
    const W = this.canvas.width, H = this.canvas.height;
    ctx.setTransform(1, 0, 0, 1, 0, 0);
    ctx.fillStyle = "#06090d";
    ctx.fillRect(0, 0, W, H);
    const [x0, y0, , x1, y1] = this.bounds;
    const pad = 16 * dpr;
    const s = Math.min((W - 2 * pad) / Math.max(1, x1 - x0), (H - 2 * pad) / Math.max(1, y1 - y0));
    const ox = W / 2 - ((x0 + x1) / 2) * s, oy = H / 2 + ((y0 + y1) / 2) * s;
    // 10 m grid
    ctx.strokeStyle = "#1a2633";
    ctx.lineWidth = 1;
    ctx.beginPath();
    for (let gx = Math.floor(x0 / 10) * 10; gx <= x1 + 10; gx += 10) { ctx.moveTo(ox + gx * s, 0); ctx.lineTo(ox + gx * s, H); }
    for (let gy = Math.floor(y0 / 10) * 10; gy <= y1 + 10; gy += 10) { ctx.moveTo(0, oy - gy * s); ctx.lineTo(W, oy - gy * s); }
    ctx.stroke();
    // ghosts
    const gr = Math.max(2 * dpr, 0.3 * s);
    if (frame.m > 0) {
      ctx.strokeStyle = "rgba(150,170,195,0.45)";
      ctx.beginPath();
      for (let j = 0; j < frame.m; j++) {
        const px = ox + frame.ghost[3 * j] * s, py = oy - frame.ghost[3 * j + 1] * s;
        ctx.moveTo(px + gr, py);
        ctx.arc(px, py, gr, 0, 2 * Math.PI);
      }
      ctx.stroke();
    }
    const keep = this._keep && this._keep.length >= frame.n ? this._keep : (this._keep = new Uint8Array(Math.max(16, frame.n)));
    for (let i = 0; i < frame.n; i++) keep[i] = Number.isNaN(frame.pos[3 * i]) ? 0 : 1;
    for (const [key, idx] of groupByColour(frame.n, frame.rgb, keep)) {
      ctx.fillStyle = cssColour(key);
      ctx.beginPath();
      for (const i of idx) {
        const px = ox + frame.pos[3 * i] * s, py = oy - frame.pos[3 * i + 1] * s;
        ctx.moveTo(px + gr, py);
        ctx.arc(px, py, gr, 0, 2 * Math.PI);
      }
      ctx.fill();
    }
    // the audience's line of sight
    const cam = this.camera;
    const cxp = ox + cam.target[0] * s, cyp = oy - cam.target[1] * s;
    const L = Math.min(W, H) * 0.45;
    const ax = cxp - Math.sin(cam.az) * L, ay = cyp + Math.cos(cam.az) * L;
    ctx.strokeStyle = "#5ab0ff";
    ctx.lineWidth = 2 * dpr;
    ctx.beginPath();
    ctx.moveTo(ax, ay);
    ctx.lineTo(ax + (cxp - ax) * 0.25, ay + (cyp - ay) * 0.25);
    ctx.stroke();
    ctx.fillStyle = "#5ab0ff";
    ctx.beginPath();
    ctx.arc(ax, ay, 4 * dpr, 0, 2 * Math.PI);
    ctx.fill();
    ctx.font = `${11 * dpr}px system-ui, sans-serif`;
    ctx.fillStyle = "#8a96a3";
    ctx.fillText("N ↑   10 m grid", 8 * dpr, 16 * dpr);
  }
}
