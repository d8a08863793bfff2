// The dashboard: wires the API, the telemetry socket, the views, the fleet table, the
// preview and the controls. Telemetry is buffered and applied once per animation frame.
// Test hook: window.skyformDashboard (stats(), rows(), measureFps(ms), selectShow(id)).
// Drones are drawn in their live LED colour (fleet rows' `led`), else the planned one.

import { Api, TelemetrySocket } from "./api.js";
import { Controls, fmtWhen, log } from "./controls.js";
import { FleetTable } from "./fleet_table.js";
import { PreviewData, ShowAxes, Timeline, renderFindings, fmtT } from "./preview.js";
import { Camera, Frame, PerspectiveView, TopView, bounds } from "./scene.js";

const IDLE_RGB = [120, 144, 176];
const NORTH_UP = new ShowAxes(0); // fleet positions with no show loaded
const STALE_MS = 600; // no telemetry frame for this long (4 Hz socket): age the last one here
const OFF_RGB = [64, 68, 78]; // a reported unlit LED, drawn dim so the drone stays visible

// The live LED colour from a fleet row (`led`, or `color`), or null when it reports none.
function liveLed(v) {
  const c = Array.isArray(v.led) ? v.led : Array.isArray(v.color) ? v.color : null;
  if (!c || c.length !== 3) return null;
  return c[0] || c[1] || c[2] ? c : OFF_RGB;
}
const $ = (id) => document.getElementById(id);

const api = new Api();
const camera = new Camera();
const persp = new PerspectiveView($("view3d"), camera);
const top = new TopView($("viewtop"), camera);
const table = new FleetTable($("fleet"));
const timeline = new Timeline({ range: $("scrub"), play: $("play"), label: $("tlabel"), live: $("golive") });
const frame = new Frame(64);

const st = {
  mode: "live", // "live": the fleet, ghosts = plan; "preview": the selected show at the timeline time
  fleet: [],
  pending: null,
  fleetAt: 0,
  telemetryFrames: 0,
  socket: "connecting",
  shows: [],
  selected: null,
  previews: new Map(), // show id → Promise<PreviewData>
  preview: null, // PreviewData of the selected show
  loaded: null, // PreviewData of the loaded show (ghosts, colours, position error)
  plan: { show_id: null, start_at: null, assignment: {}, offset: 0 },
  slotOf: new Map(), // sysid → slot (from the plan)
  highlight: new Set(), // slots named by the clicked finding
  ghostPos: new Float32Array(0),
  ghostRgb: new Uint8Array(0),
  fleetBounds: [-10, -10, 0, 10, 10, 20],
  rafFrames: 0,
  fitKey: "",
  restaleAt: 0,
  enu: new Float32Array(3),
  rows: [], // the fleet table rows last applied (test hook)
  planAt: new Float32Array(3), // one slot's planned ENU position (position error)
  rejectedSeq: 0, // bumped per rejected-file preview and per show picked (the latest wins)
};

// ---- data ---------------------------------------------------------------------------

// PreviewData with its view bounds (the trajectory's, 3 m of margin).
function previewData(raw, axes) {
  const pd = new PreviewData(raw, axes);
  const b = bounds(pd.pos);
  pd.bounds = [b[0] - 3, b[1] - 3, b[2], b[3] + 3, b[4] + 3, b[5] + 3];
  return pd;
}

function getPreview(id) {
  if (!st.previews.has(id)) {
    const axes = api.get(`/dashboard/shows/${id}/axes`).then((a) => new ShowAxes(a.heading_deg));
    const p = Promise.all([api.get(`/shows/${id}/preview?frames=200`), axes]).then(([raw, ax]) => previewData(raw, ax));
    p.catch(() => st.previews.delete(id));
    st.previews.set(id, p);
  }
  return st.previews.get(id);
}

async function refreshPlan() {
  try {
    const p = await api.get("/dashboard/plan");
    st.plan = { ...p, offset: p.server_time - Date.now() / 1000 };
    st.slotOf = new Map(Object.entries(p.assignment).map(([slot, sysid]) => [sysid, Number(slot)]));
    if (p.show_id && (!st.loaded || st.loaded.showId !== p.show_id)) {
      st.loaded = await getPreview(p.show_id);
      top.bounds = st.loaded.bounds;
      camera.fitted = false;
    } else if (!p.show_id) st.loaded = null;
    $("plan").textContent = p.show_id
      ? `loaded ${p.show_id}${p.start_at ? `, start ${fmtWhen(p.start_at)}` : ", not started"}`
      : "no show loaded";
  } catch (e) {
    $("plan").textContent = `plan: ${e.status === 401 ? authWhy() : e.status ? e.message : "GCS unreachable"}`;
  }
  renderConn();
}

async function refreshShows() {
  try {
    st.shows = await api.get("/shows");
  } catch (e) {
    log(`shows: ${e.status === 401 ? authWhy() : e.message}`, "warn");
    return;
  }
  const sel = $("shows");
  const keep = st.selected ? st.selected.id : sel.value;
  sel.replaceChildren(new Option("— pick a show —", ""));
  for (const s of st.shows) {
    const o = new Option(`${s.name} · ${s.drones} drones · ${fmtT(s.duration)}${s.loaded ? " · loaded" : ""}`, s.id);
    sel.appendChild(o);
  }
  sel.value = st.shows.some((s) => s.id === keep) ? keep : "";
  st.selected = st.shows.find((s) => s.id === sel.value) || null;
}

async function selectShow(id) {
  st.rejectedSeq++; // a rejected file's preview still on its way no longer replaces this one
  await refreshShows();
  $("shows").value = id;
  st.selected = st.shows.find((s) => s.id === id) || null;
  if (!st.selected) return;
  renderFindings($("findings"), st.selected.warnings || [], jumpTo);
  $("findings-title").textContent = `Findings: ${st.selected.name}`;
  st.preview = await getPreview(id);
  timeline.setDuration(st.preview.duration);
  top.bounds = st.preview.bounds;
  setMode("preview");
  timeline.jump(0);
}

// A rejected upload: the GCS stores nothing, so the file the operator dropped is sampled
// (POST /dashboard/preview) and previewed, and its findings jump into that preview.
async function previewRejected(file, name, findings) {
  const seq = ++st.rejectedSeq;
  let raw;
  try {
    raw = await api.previewFile(file);
  } catch (e) {
    log(`no preview of ${name}: ${e.message}`, "warn"); // findings stay listed, not clickable
    return;
  }
  if (seq !== st.rejectedSeq) return; // another drop or a show picked meanwhile
  st.preview = previewData({ ...raw, show_id: `rejected:${seq}:${name}` }, new ShowAxes(raw.heading_deg));
  st.selected = null; // nothing to load: Load / Start act on stored shows only
  $("shows").value = "";
  timeline.setDuration(st.preview.duration);
  top.bounds = st.preview.bounds;
  setMode("preview");
  timeline.jump(0);
  renderFindings($("findings"), findings, jumpTo);
}

function jumpTo(f) {
  if (!st.preview) return;
  setMode("preview");
  timeline.setPlaying(false);
  if (f.t != null) timeline.jump(f.t);
  st.highlight = new Set(f.drones || []);
}

function setMode(mode) {
  st.mode = mode;
  if (mode === "live") st.highlight = new Set();
  $("golive").setAttribute("aria-pressed", String(mode === "live"));
  document.body.dataset.mode = mode;
  camera.fitted = false;
}

function showTimeNow() {
  const p = st.plan;
  if (!p.start_at) return 0;
  return Date.now() / 1000 + p.offset - p.start_at;
}

// Show time [s] at which fleet row v's position was sampled: the agent's own sample time
// (`sampled_utc`, on the clock its show runs on: the plan it tracks at that sample), else
// the GCS's receipt of it (`last_seen`, GCS UTC s, the clock `start_at` is on), else now
// less its age (`age_s` as of the snapshot, plus `late` s since the snapshot came in).
// 0 before a start.
function sampleShowTime(v, tShow, late) {
  const p = st.plan;
  if (!p.start_at) return 0;
  if (typeof v.sampled_utc === "number") return v.sampled_utc - p.start_at;
  if (typeof v.last_seen === "number") return v.last_seen - p.start_at;
  return tShow - late - (v.age_s ?? 0);
}

// ---- per animation frame --------------------------------------------------------------

function applyFleet() {
  const fleet = st.pending;
  st.pending = null;
  st.fleet = fleet;
  const tShow = showTimeNow();
  const L = st.loaded;
  // ages are as of the snapshot: add the time since it arrived, so a fleet the GCS stopped
  // reporting (socket down, GCS restarting) goes silent in the table instead of looking fresh
  const late = Math.max(0, performance.now() - st.fleetAt) / 1000;
  const ax = L ? L.axes : NORTH_UP;
  const e = st.enu, plan = st.planAt;
  const rows = new Array(fleet.length);
  for (let i = 0; i < fleet.length; i++) {
    const v = fleet[i];
    const slot = v.slot ?? st.slotOf.get(v.sysid) ?? null;
    let posErr = null;
    if (L && v.pos && slot != null && slot >= 1 && slot <= L.n) {
      // against the plan when the position was sampled, not now: a report `age_s` old
      // compared with the plan at now reads as (telemetry delay × speed) of error
      L.sampleOne(sampleShowTime(v, tShow, late), slot - 1, plan, 0);
      ax.toEnu(v.pos, 0, e, 0);
      posErr = Math.hypot(e[0] - plan[0], e[1] - plan[1], e[2] - plan[2]);
    }
    rows[i] = {
      sysid: v.sysid, state: v.state, online: v.online, battery: v.battery, posErr,
      clock_offset_ms: v.clock_offset_ms, link_quality: v.link_quality,
      age: v.age_s == null ? null : v.age_s + late, slot,
    };
  }
  table.setData(rows);
  st.rows = rows;
  if (!L) {
    const flat = new Float32Array(fleet.length * 3).fill(NaN);
    fleet.forEach((v, i) => { if (v.pos) ax.toEnu(v.pos, 0, flat, 3 * i); });
    const b = bounds(flat);
    st.fleetBounds = [b[0] - 5, b[1] - 5, b[2], b[3] + 5, b[4] + 5, b[5] + 5];
  }
}

function buildFrame(nowMs) {
  if (st.mode === "preview" && st.preview) {
    const P = st.preview;
    const t = timeline.tick(nowMs);
    frame.ensure(P.n);
    frame.n = P.n;
    frame.m = 0;
    P.sample(t, frame.pos, frame.rgb);
    for (let i = 0; i < P.n; i++) { frame.sysid[i] = i + 1; frame.pair[i] = -1; frame.hl[i] = st.highlight.has(i + 1) ? 1 : 0; }
    timeline.show(t, P.duration, "preview");
    return P.bounds;
  }
  timeline.tick(nowMs);
  const fleet = st.fleet;
  const L = st.loaded;
  const tShow = showTimeNow();
  if (L) {
    if (st.ghostPos.length !== L.n * 3) { st.ghostPos = new Float32Array(L.n * 3); st.ghostRgb = new Uint8Array(L.n * 3); }
    L.sample(tShow, st.ghostPos, st.ghostRgb);
  }
  const n = fleet.length;
  const ax = L ? L.axes : NORTH_UP;
  frame.ensure(Math.max(n, L ? L.n : 0));
  frame.n = n;
  frame.m = L ? L.n : 0;
  if (L) frame.ghost.set(st.ghostPos);
  for (let i = 0; i < n; i++) {
    const v = fleet[i];
    const o = 3 * i;
    if (v.pos) ax.toEnu(v.pos, 0, frame.pos, o);
    else frame.pos[o] = NaN;
    const slot = v.slot ?? st.slotOf.get(v.sysid) ?? null;
    // live LED colour (agent/vehicle report) first, else the plan's colour for the slot
    const led = liveLed(v);
    const g = L && slot != null && slot >= 1 && slot <= L.n ? slot - 1 : -1;
    const c = led || (g >= 0 ? [st.ghostRgb[3 * g], st.ghostRgb[3 * g + 1], st.ghostRgb[3 * g + 2]] : IDLE_RGB);
    frame.rgb[o] = c[0]; frame.rgb[o + 1] = c[1]; frame.rgb[o + 2] = c[2];
    frame.sysid[i] = v.sysid;
    frame.pair[i] = g;
    frame.hl[i] = 0;
  }
  // After the show's end the clock stops at its duration ("live 4:01 / 1:59.5" counted on).
  const dur = L ? L.duration : 0;
  const ended = st.plan.start_at && L && tShow > dur;
  const what = !st.plan.start_at ? "live (not started)" : ended ? "live (show over)" : "live";
  timeline.show(ended ? dur : Math.max(0, tShow), dur, what);
  return L ? L.bounds : st.fleetBounds;
}

// Mean milliseconds per animation frame spent in each part of the loop (test hook).
const cost = { frames: 0, build: 0, persp: 0, top: 0, table: 0 };
let mark = 0;
function spent(part) {
  const now = performance.now();
  cost[part] += now - mark;
  mark = now;
}

function loop(nowMs) {
  st.rafFrames++;
  cost.frames++;
  mark = performance.now();
  const quiet = mark - st.fleetAt;
  if (!st.pending && st.fleetAt && quiet > STALE_MS && mark - st.restaleAt > 250) {
    st.pending = st.fleet; // nothing new: age the last snapshot (see applyFleet)
    st.restaleAt = mark;
  }
  if (st.pending) applyFleet();
  const b = buildFrame(nowMs);
  const key = `${st.mode}:${st.preview ? st.preview.showId : ""}:${st.loaded ? st.loaded.showId : ""}`;
  const aspect = persp.aspect();
  // refit when the window changes shape a lot (the fit depends on the view's aspect)
  if (camera.fitted && Math.abs(Math.log(aspect / camera.fitAspect)) > 0.15) camera.fitted = false;
  if (!camera.fitted || key !== st.fitKey) {
    if (frame.n || frame.m) {
      camera.fit(b, aspect);
      const show = st.mode === "preview" ? st.preview : st.loaded;
      if (key !== st.fitKey && show) camera.faceShow(show.pos);
      st.fitKey = key;
    }
  }
  top.bounds = b;
  spent("build");
  persp.draw(frame);
  spent("persp");
  top.draw(frame);
  spent("top");
  table.render();
  spent("table");
  const c = table.counts;
  const stale = st.fleetAt && quiet > 1000 ? ` · no telemetry for ${(quiet / 1000).toFixed(0)} s` : "";
  const summary = `${st.fleet.length} vehicles · ${c[2]} red · ${c[1]} amber${stale}`;
  if ($("summary").textContent !== summary) $("summary").textContent = summary;
  requestAnimationFrame(loop);
}

// ---- wiring ---------------------------------------------------------------------------

const socket = new TelemetrySocket(
  api,
  (fleet) => { st.pending = fleet; st.fleetAt = performance.now(); st.telemetryFrames++; },
  (s) => { st.socket = s; renderConn(); },
);

// 401 from the GCS: no token, or one it does not take (both close the socket the same way)
function authWhy() { return api.token ? "token rejected" : "token needed"; }

function renderConn() {
  let s = st.socket;
  if (s.startsWith("closed") && api.unauthorized) s = `closed: ${authWhy()}`;
  const el = $("conn");
  if (el.textContent !== s) el.textContent = s;
  el.dataset.state = s === "live" ? "ok" : s.startsWith("closed") ? "bad" : "warn";
}

new Controls(api, {
  onToken: () => { socket.restart(); refreshShows(); refreshPlan(); },
  onShows: () => { refreshShows(); refreshPlan(); },
  onFleetAction: () => { timeline.setPlaying(false); setMode("live"); }, // show the fleet, not a preview
  onUploaded: (show) => selectShow(show.id),
  onRejected: (name, findings, why, file) => {
    $("findings-title").textContent = `Findings: ${name} (rejected)`;
    const list = findings.length ? findings : [{ severity: "error", rule: "upload", message: why }];
    renderFindings($("findings"), list, null); // clickable once the file's preview is in
    if (file && list.some((f) => f.t != null || (f.drones && f.drones.length))) previewRejected(file, name, list);
  },
  selectedShow: () => st.selected,
  fleetSize: () => st.fleet.length,
});

$("shows").addEventListener("change", (e) => { if (e.target.value) selectShow(e.target.value); });
timeline.onScrub = () => { if (st.preview) setMode("preview"); };
timeline.onLive = () => setMode("live");
persp.onInteract = () => {};

function measureFps(ms = 3000) {
  return new Promise((resolve) => {
    const gaps = [];
    let first = 0, last = 0;
    for (const k of Object.keys(cost)) cost[k] = 0;
    const step = (t) => {
      if (!first) first = t;
      else gaps.push(t - last);
      last = t;
      if (t - first < ms) requestAnimationFrame(step);
      else {
        gaps.sort((a, b) => a - b);
        resolve({
          fps: (gaps.length / (last - first)) * 1000,
          frames: gaps.length,
          p95_ms: gaps[Math.floor(gaps.length * 0.95)] || 0,
          max_ms: gaps[gaps.length - 1] || 0,
          // where a frame's time goes: mean ms per frame in each part of the loop
          cost_ms: Object.fromEntries(
            ["build", "persp", "top", "table"].map((k) => [k, cost.frames ? cost[k] / cost.frames : 0]),
          ),
        });
      }
    };
    requestAnimationFrame(step);
  });
}

window.skyformDashboard = {
  stats() {
    const points = [];
    for (let i = 0; i < frame.n; i++) {
      if (!frame.drawn[i]) continue;
      points.push({ sysid: frame.sysid[i], x: frame.sx[i], y: frame.sy[i], rgb: [frame.rgb[3 * i], frame.rgb[3 * i + 1], frame.rgb[3 * i + 2]] });
    }
    return {
      mode: st.mode, drones: frame.n, drawn: persp.drawnCount, ghosts: frame.m, points,
      fleet: st.fleet.length, telemetryFrames: st.telemetryFrames, socket: st.socket,
      tableRows: table.rows.length, tableRenders: table.renders, visibleRows: table.visibleRows(),
      counts: table.counts, rafFrames: st.rafFrames, loaded: st.loaded ? st.loaded.showId : null,
      selected: st.selected ? st.selected.id : null, preview: st.preview ? st.preview.showId : null,
      highlight: [...st.highlight].sort((a, b) => a - b),
    };
  },
  rows: () => st.rows, // the fleet table's rows (posErr [m], age [s], ...)
  measureFps,
  camera,
  selectShow,
  setMode,
  refresh: () => Promise.all([refreshShows(), refreshPlan()]),
};

socket.start();
refreshShows();
refreshPlan();
setInterval(refreshPlan, 2000);
requestAnimationFrame(loop);
