// Operator controls: token entry, drag-and-drop upload, load, start at a time, and
// hold / land / RTL / abort behind a confirmation dialog.

import { ApiError } from "./api.js";

export function log(msg, level = "info") {
  const box = document.getElementById("log");
  const li = document.createElement("li");
  li.className = `log-${level}`;
  li.textContent = `${new Date().toLocaleTimeString()} ${msg}`;
  box.prepend(li);
  while (box.children.length > 50) box.lastChild.remove();
}

// A UTC instant (s since the epoch) in the operator's zone, named, and in UTC: the GCS,
// the agents and `--start-at` speak UTC, the clock on the wall may not.
export function fmtWhen(sec, withDate = false) {
  const d = new Date(sec * 1000);
  const opts = { hour: "2-digit", minute: "2-digit", second: "2-digit", timeZoneName: "short" };
  const local = withDate ? d.toLocaleString([], { ...opts, year: "numeric", month: "short", day: "numeric" }) : d.toLocaleTimeString([], opts);
  const utc = d.toISOString().replace("T", " ").slice(withDate ? 0 : 11, 19);
  return `${local} (${utc} UTC)`;
}

const describe = (e) => {
  if (!(e instanceof ApiError)) return String(e && e.message ? e.message : e);
  const d = e.detail;
  if (d && typeof d === "object") {
    const extra = d.not_ready ? `: ${Object.entries(d.not_ready).slice(0, 5).map(([k, v]) => `${k} ${v}`).join("; ")}` : "";
    return `${e.status} ${d.message || JSON.stringify(d)}${extra}`;
  }
  return `${e.status} ${d || e.message}`;
};

const delivery = (d) =>
  `${d.acked.length} acked, ${Object.keys(d.refused).length} refused, ${d.missing.length} missing` +
  (d.missing.length ? ` (${d.missing.slice(0, 10).join(", ")})` : "");

// Ask before a command reaches the fleet; resolves true on confirm.
export function confirmAction(title, text, danger = false) {
  const dlg = document.getElementById("confirm");
  document.getElementById("confirm-title").textContent = title;
  document.getElementById("confirm-text").textContent = text;
  const ok = document.getElementById("confirm-ok");
  ok.classList.toggle("danger", danger);
  ok.textContent = title;
  return new Promise((resolve) => {
    dlg.addEventListener("close", () => resolve(dlg.returnValue === "ok"), { once: true });
    dlg.returnValue = "";
    dlg.showModal();
    document.getElementById("confirm-cancel").focus();
  });
}

export class Controls {
  constructor(api, hooks) {
    this.api = api;
    this.hooks = hooks; // {onToken, onShows, onFleetAction, onUploaded(show), onRejected(name, findings, why, file), selectedShow(), fleetSize()}
    this._token();
    this._upload();
    this._showButtons();
    this._commands();
  }

  _token() {
    const input = document.getElementById("token");
    input.value = this.api.token;
    document.getElementById("token-form").addEventListener("submit", (e) => {
      e.preventDefault();
      this.api.setToken(input.value);
      log(this.api.token ? "token saved" : "token cleared");
      this.hooks.onToken();
    });
  }

  _upload() {
    const zone = document.getElementById("drop");
    const file = document.getElementById("file");
    const send = async (f) => {
      if (!f) return;
      log(`uploading ${f.name} (${f.size} bytes)`);
      try {
        const show = await this.api.uploadShow(f);
        log(`accepted ${show.name} (${show.drones} drones, ${show.duration.toFixed(1)} s, id ${show.id}); ${show.warnings.length} warnings`, "ok");
        await this.hooks.onUploaded(show);
      } catch (e) {
        const findings = e instanceof ApiError && e.detail && Array.isArray(e.detail.findings) ? e.detail.findings : [];
        log(`rejected ${f.name}: ${describe(e)}${findings.length ? `, ${findings.length} findings` : ""}`, "bad");
        this.hooks.onRejected(f.name, findings, describe(e), f);
      }
    };
    zone.addEventListener("dragover", (e) => { e.preventDefault(); zone.classList.add("over"); });
    zone.addEventListener("dragleave", () => zone.classList.remove("over"));
    zone.addEventListener("drop", (e) => {
      e.preventDefault();
      zone.classList.remove("over");
      send(e.dataTransfer.files[0]);
    });
    zone.addEventListener("click", () => file.click());
    zone.addEventListener("keydown", (e) => { if (e.key === "Enter" || e.key === " ") { e.preventDefault(); file.click(); } });
    file.addEventListener("change", () => { send(file.files[0]); file.value = ""; });
  }

  _showButtons() {
    document.getElementById("load").addEventListener("click", async () => {
      const show = this.hooks.selectedShow();
      if (!show) return log("pick a show first", "warn");
      if (!(await confirmAction("Load", `Load “${show.name}” (${show.drones} drones) onto the fleet?`))) return;
      try {
        const r = await this.api.post(`/shows/${show.id}/load`, {});
        log(`loaded ${show.id}: ${delivery(r.delivery)}`, r.delivery.complete ? "ok" : "warn");
        this.hooks.onFleetAction();
      } catch (e) { log(`load failed: ${describe(e)}`, "bad"); }
      this.hooks.onShows();
    });
    document.getElementById("start").addEventListener("click", async () => {
      const show = this.hooks.selectedShow();
      if (!show) return log("pick a show first", "warn");
      const at = document.getElementById("start-at").value;
      const inS = Number(document.getElementById("start-in").value);
      const body = at ? { at: new Date(at).toISOString() } : { in_s: inS > 0 ? inS : 30 };
      const when = body.at ? `at ${fmtWhen(new Date(body.at).getTime() / 1000, true)}` : `in ${body.in_s} s`;
      if (!(await confirmAction("Start", `Start “${show.name}” ${when}?`, true))) return;
      try {
        const r = await this.api.post(`/shows/${show.id}/start`, body);
        log(`start at ${fmtWhen(r.start_at)}: ${delivery(r.delivery)}`, r.delivery.complete ? "ok" : "warn");
        this.hooks.onFleetAction();
      } catch (e) { log(`start refused: ${describe(e)}`, "bad"); }
      this.hooks.onShows();
    });
  }

  _commands() {
    for (const btn of document.querySelectorAll("[data-command]")) {
      btn.addEventListener("click", async () => {
        const kind = btn.dataset.command;
        const n = this.hooks.fleetSize();
        const label = kind === "rtl" ? "RTL" : kind[0].toUpperCase() + kind.slice(1);
        const ok = await confirmAction(label, `Send ${label.toUpperCase()} to all ${n} vehicles?`, kind === "abort" || kind === "land");
        if (!ok) return log(`${kind} cancelled`);
        this.hooks.onFleetAction();
        try {
          const d = await this.api.post(`/fleet/${kind}`);
          log(`${kind}: ${delivery(d)}`, d.complete ? "ok" : "warn");
        } catch (e) { log(`${kind} failed: ${describe(e)}`, "bad"); }
      });
    }
  }
}
