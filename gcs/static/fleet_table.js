// The fleet table: virtualised rows (a pool of DOM rows moved over a spacer), sortable
// columns, amber/red thresholds with a shape marker so colour is never the only cue.
// setData() may be called often; the DOM is touched at most once per animation frame.

const ROW_H = 26;
const OK = 0, WARN = 1, BAD = 2;
const MARK = ["", "▲ ", "■ "];

export const THRESHOLDS = {
  battery: [0.3, 0.15], // state of charge below: amber, red
  posErr: [1.0, 3.0], // m above
  clock: [20, 50], // |ms| above (50 ms: the start gate)
  link: [0.7, 0.4], // quality below
  age: [1.0, 3.0], // s since last message above
};

const below = (v, [a, r]) => (v == null ? OK : v < r ? BAD : v < a ? WARN : OK);
const above = (v, [a, r]) => (v == null ? OK : v > r ? BAD : v > a ? WARN : OK);
const fix = (v, d) => (v == null || Number.isNaN(v) ? "—" : v.toFixed(d));

export const COLUMNS = [
  { key: "sysid", label: "sysid", value: (r) => r.sysid, text: (r) => String(r.sysid), level: () => OK },
  {
    key: "state", label: "state", value: (r) => r.state,
    text: (r) => (r.online ? r.state : `${r.state} (offline)`),
    level: (r) => (!r.online || ["abort", "failsafe", "error"].includes(r.state) ? BAD : OK),
  },
  {
    key: "battery", label: "battery %", value: (r) => r.battery ?? -1,
    text: (r) => (r.battery == null ? "—" : (r.battery * 100).toFixed(0)),
    level: (r) => below(r.battery, THRESHOLDS.battery),
  },
  {
    key: "posErr", label: "pos err m", value: (r) => r.posErr ?? -1,
    text: (r) => fix(r.posErr, 2), level: (r) => above(r.posErr, THRESHOLDS.posErr),
  },
  {
    key: "clock", label: "clock ms", value: (r) => (r.clock_offset_ms == null ? -1 : Math.abs(r.clock_offset_ms)),
    text: (r) => fix(r.clock_offset_ms, 1),
    level: (r) => above(r.clock_offset_ms == null ? null : Math.abs(r.clock_offset_ms), THRESHOLDS.clock),
  },
  {
    key: "link", label: "link %", value: (r) => r.link_quality ?? -1,
    text: (r) => (r.link_quality == null ? "—" : (r.link_quality * 100).toFixed(0)),
    level: (r) => below(r.link_quality, THRESHOLDS.link),
  },
  {
    key: "age", label: "last seen s", value: (r) => r.age,
    text: (r) => fix(r.age, 1), level: (r) => above(r.age, THRESHOLDS.age),
  },
];

export class FleetTable {
  constructor(root) {
    this.root = root;
    this.rows = [];
    this.order = [];
    this.sortKey = "sysid";
    this.sortDir = 1;
    this.dirty = true;
    this.sortDirty = true;
    this.renders = 0;
    this.counts = [0, 0, 0];
    this.onSelect = () => {};
    this._build();
  }

  _build() {
    const head = document.createElement("div");
    head.className = "ft-row ft-head";
    head.setAttribute("role", "row");
    this.headCells = COLUMNS.map((c) => {
      const b = document.createElement("button");
      b.type = "button";
      b.className = "ft-cell";
      b.setAttribute("role", "columnheader");
      b.dataset.key = c.key;
      b.textContent = c.label;
      b.addEventListener("click", () => this.sortBy(c.key));
      head.appendChild(b);
      return b;
    });
    this.scroll = document.createElement("div");
    this.scroll.className = "ft-scroll";
    this.scroll.tabIndex = 0;
    this.spacer = document.createElement("div");
    this.spacer.className = "ft-spacer";
    this.scroll.appendChild(this.spacer);
    this.scroll.addEventListener("scroll", () => { this.dirty = true; }, { passive: true });
    this.root.setAttribute("role", "grid");
    this.root.append(head, this.scroll);
    this.pool = [];
    this._updateHeads();
  }

  sortBy(key) {
    if (this.sortKey === key) this.sortDir = -this.sortDir;
    else { this.sortKey = key; this.sortDir = 1; }
    this._updateHeads();
    this.sortDirty = true;
    this.dirty = true;
  }

  _updateHeads() {
    for (const h of this.headCells) {
      const on = h.dataset.key === this.sortKey;
      h.setAttribute("aria-sort", on ? (this.sortDir > 0 ? "ascending" : "descending") : "none");
      h.classList.toggle("sorted", on);
    }
  }

  // rows: [{sysid, state, online, battery, posErr, clock_offset_ms, link_quality, age}]
  setData(rows) {
    this.rows = rows;
    this.sortDirty = true;
    this.dirty = true;
  }

  _sort() {
    const col = COLUMNS.find((c) => c.key === this.sortKey) || COLUMNS[0];
    const vals = this.rows.map(col.value);
    const idx = this.rows.map((_, i) => i);
    const d = this.sortDir;
    idx.sort((a, b) => {
      const x = vals[a], y = vals[b];
      if (x < y) return -d;
      if (x > y) return d;
      return this.rows[a].sysid - this.rows[b].sysid;
    });
    this.order = idx;
    const counts = [0, 0, 0];
    for (const r of this.rows) counts[this._rowLevel(r)]++;
    this.counts = counts;
    this.sortDirty = false;
  }

  _rowLevel(r) {
    let lv = OK;
    for (const c of COLUMNS) lv = Math.max(lv, c.level(r));
    return lv;
  }

  _row() {
    const el = document.createElement("div");
    el.className = "ft-row";
    el.setAttribute("role", "row");
    el.cells = COLUMNS.map(() => {
      const c = document.createElement("div");
      c.className = "ft-cell";
      c.setAttribute("role", "gridcell");
      el.appendChild(c);
      return c;
    });
    el.addEventListener("click", () => this.onSelect(Number(el.dataset.sysid)));
    this.spacer.appendChild(el);
    return el;
  }

  // Called from the animation frame: re-render only what is visible, only when dirty.
  render() {
    if (!this.dirty) return;
    if (this.sortDirty) this._sort();
    this.dirty = false;
    this.renders++;
    const n = this.order.length;
    this.spacer.style.height = `${n * ROW_H}px`;
    const top = this.scroll.scrollTop;
    const vis = Math.ceil((this.scroll.clientHeight || 400) / ROW_H) + 4;
    const first = Math.max(0, Math.floor(top / ROW_H) - 2);
    const count = Math.max(0, Math.min(vis, n - first));
    while (this.pool.length < count) this.pool.push(this._row());
    for (let k = 0; k < this.pool.length; k++) {
      const el = this.pool[k];
      if (k >= count) { if (!el.hidden) el.hidden = true; continue; }
      el.hidden = false;
      const i = first + k;
      const r = this.rows[this.order[i]];
      el.style.transform = `translateY(${i * ROW_H}px)`;
      el.dataset.sysid = r.sysid;
      let worst = OK;
      for (let c = 0; c < COLUMNS.length; c++) {
        const col = COLUMNS[c];
        const lv = col.level(r);
        worst = Math.max(worst, lv);
        const txt = MARK[lv] + col.text(r);
        const cell = el.cells[c];
        if (cell.textContent !== txt) cell.textContent = txt;
        const cls = lv === BAD ? "ft-cell bad" : lv === WARN ? "ft-cell warn" : "ft-cell";
        if (cell.className !== cls) cell.className = cls;
      }
      const rcls = worst === BAD ? "ft-row bad" : worst === WARN ? "ft-row warn" : "ft-row";
      if (el.className !== rcls) el.className = rcls;
    }
  }

  visibleRows() { return this.pool.filter((el) => !el.hidden).length; }
}
