// REST and telemetry-socket access to the GCS (bearer token from the token box or ?token=,
// kept in local storage; never in the socket's URL).

const TOKEN_KEY = "skyform.token";

export class ApiError extends Error {
  constructor(status, detail) {
    super(typeof detail === "string" ? detail : (detail && detail.message) || `HTTP ${status}`);
    this.status = status;
    this.detail = detail;
  }
}

export class Api {
  constructor(base = "api/v1") {
    this.base = base;
    this.token = localStorage.getItem(TOKEN_KEY) || "";
    // the GCS answered 401 to the last request (no token, or a wrong one); cleared by any
    // answer that is not 401. A socket refused at the handshake cannot say why, this can.
    this.unauthorized = false;
    // /?token=T (the URL `skyform gcs` prints): saved like a pasted token, then taken
    // out of the address bar, so it is neither bookmarked nor shared with the page.
    const params = new URLSearchParams(location.search);
    if (params.has("token")) {
      const fromUrl = params.get("token") || "";
      if (fromUrl.trim()) this.setToken(fromUrl);
      params.delete("token");
      const q = params.toString();
      history.replaceState(history.state, "", `${location.pathname}${q ? `?${q}` : ""}${location.hash}`);
    }
  }

  setToken(token) {
    this.token = token.trim();
    this.unauthorized = false;
    if (this.token) localStorage.setItem(TOKEN_KEY, this.token);
    else localStorage.removeItem(TOKEN_KEY);
  }

  headers(extra = {}) {
    const h = { ...extra };
    if (this.token) h.Authorization = `Bearer ${this.token}`;
    return h;
  }

  async request(method, path, { json, body, headers } = {}) {
    const init = { method, headers: this.headers(headers) };
    if (json !== undefined) {
      init.body = JSON.stringify(json);
      init.headers["Content-Type"] = "application/json";
    } else if (body !== undefined) {
      init.body = body;
    }
    const r = await fetch(`${this.base}${path}`, init);
    this.unauthorized = r.status === 401;
    const text = await r.text();
    let data = null;
    if (text) {
      try { data = JSON.parse(text); } catch { data = text; }
    }
    if (!r.ok) throw new ApiError(r.status, data && data.detail !== undefined ? data.detail : data);
    return data;
  }

  get(path) { return this.request("GET", path); }
  post(path, json) { return this.request("POST", path, { json }); }

  uploadShow(file) {
    const q = encodeURIComponent(file.name || "upload.json");
    return this.request("POST", `/shows?filename=${q}`, {
      body: file,
      headers: { "Content-Type": "application/octet-stream" },
    });
  }

  // Sampled positions of a show file the GCS does not store (a rejected upload), in the
  // shape of GET /shows/{id}/preview plus heading_deg (POST /dashboard/preview).
  previewFile(file, frames = 200) {
    const q = encodeURIComponent(file.name || "upload.json");
    return this.request("POST", `/dashboard/preview?filename=${q}&frames=${frames}`, {
      body: file,
      headers: { "Content-Type": "application/octet-stream" },
    });
  }

  // The socket's URL carries no token (access logs print URLs): a browser cannot set
  // an Authorization header on a WebSocket, so the token goes as a subprotocol,
  // "bearer.<base64url of its UTF-8>" beside "skyform.v1" (the one the GCS answers).
  telemetryUrl() {
    const u = new URL(`${this.base}/telemetry`, location.href);
    u.protocol = u.protocol === "https:" ? "wss:" : "ws:";
    return u.toString();
  }

  telemetryProtocols() {
    const protos = ["skyform.v1"];
    if (this.token) {
      const bytes = new TextEncoder().encode(this.token);
      let bin = "";
      for (const b of bytes) bin += String.fromCharCode(b);
      protos.push(`bearer.${btoa(bin).replace(/\+/g, "-").replace(/\//g, "_").replace(/=+$/, "")}`);
    }
    return protos;
  }
}

// A telemetry socket that reconnects with backoff (0.5 s to 5 s) and hands each
// fleet snapshot to onFleet; onStatus gets "connecting" | "live" | "closed: why".
export class TelemetrySocket {
  constructor(api, onFleet, onStatus) {
    this.api = api;
    this.onFleet = onFleet;
    this.onStatus = onStatus;
    this.ws = null;
    this.backoff = 500;
    this.timer = 0;
    this.stopped = false;
  }

  start() {
    this.stopped = false;
    this.connect();
  }

  restart() {
    this.backoff = 500;
    clearTimeout(this.timer);
    if (this.ws) {
      this.ws.onclose = null;
      this.ws.close();
    }
    this.connect();
  }

  connect() {
    this.onStatus("connecting");
    const ws = new WebSocket(this.api.telemetryUrl(), this.api.telemetryProtocols());
    this.ws = ws;
    ws.onopen = () => { this.backoff = 500; this.onStatus("live"); };
    ws.onmessage = (ev) => {
      try { this.onFleet(JSON.parse(ev.data)); } catch { /* a torn frame: the next one supersedes it */ }
    };
    ws.onerror = () => {};
    ws.onclose = (ev) => {
      if (this.stopped) return;
      this.onStatus(ev.code === 1008 ? "closed: token needed" : "closed: reconnecting");
      this.timer = setTimeout(() => this.connect(), this.backoff);
      this.backoff = Math.min(5000, this.backoff * 2);
    };
  }
}
