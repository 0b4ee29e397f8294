// Shared helpers for the dashboard pages: API calls (with the token for writes), safe DOM building,
// polling, formatting. Everything a user typed reaches the page through textContent, never innerHTML.
"use strict";

const Canary = (() => {
  const TOKEN_KEY = "canary.token";

  class ApiError extends Error {
    constructor(status, message, detail) {
      super(message);
      this.status = status;
      this.detail = detail;
    }
  }

  function getToken() {
    try {
      return localStorage.getItem(TOKEN_KEY) || "";
    } catch (_e) {
      return "";
    }
  }

  function setToken(value) {
    if (value) localStorage.setItem(TOKEN_KEY, value);
    else localStorage.removeItem(TOKEN_KEY);
    updateTokenButton();
  }

  // Turns a FastAPI error body into one readable sentence (validation errors list every field).
  function errorMessage(status, body) {
    const detail = body && body.detail;
    if (typeof detail === "string") return detail;
    if (Array.isArray(detail)) {
      return detail
        .map((d) => {
          const loc = (d.loc || []).filter((p) => p !== "body" && p !== "query").join(".");
          return loc ? `${loc}: ${d.msg}` : d.msg;
        })
        .join("; ");
    }
    return `HTTP ${status}`;
  }

  async function request(path, options = {}) {
    const headers = { Accept: "application/json", ...(options.headers || {}) };
    const write = options.method && options.method !== "GET";
    if (write) {
      const token = getToken();
      if (token) headers.Authorization = `Bearer ${token}`;
    }
    let body = options.body;
    if (body !== undefined && typeof body !== "string") {
      headers["Content-Type"] = "application/json";
      body = JSON.stringify(body);
    }
    const response = await fetch(path, { method: options.method || "GET", headers, body });
    const type = response.headers.get("content-type") || "";
    const payload = type.includes("json") ? await response.json().catch(() => null) : await response.text();
    if (!response.ok) {
      throw new ApiError(response.status, errorMessage(response.status, payload), payload && payload.detail);
    }
    return payload;
  }

  // A write: asks for the token once if the server says it is missing or wrong, then retries.
  async function write(path, body, method = "POST") {
    try {
      return await request(path, { method, body });
    } catch (err) {
      if (err instanceof ApiError && (err.status === 401 || err.status === 403)) {
        const ok = await askToken(err.status === 401 && getToken() ? "The saved token was refused." : "");
        if (ok) return request(path, { method, body });
      }
      throw err;
    }
  }

  // Builds an element. Strings become text nodes, so user data can never become markup.
  function el(tag, attrs, ...children) {
    const node = document.createElement(tag);
    for (const [key, value] of Object.entries(attrs || {})) {
      if (value === undefined || value === null || value === false) continue;
      if (key === "class") node.className = value;
      else if (key === "text") node.textContent = String(value);
      else if (key === "dataset") Object.assign(node.dataset, value);
      else if (key.startsWith("on") && typeof value === "function") node.addEventListener(key.slice(2), value);
      else if (key === "href") node.setAttribute("href", safeHref(value));
      else node.setAttribute(key, value === true ? "" : String(value));
    }
    for (const child of children.flat()) {
      if (child === undefined || child === null || child === false) continue;
      node.append(child instanceof Node ? child : document.createTextNode(String(child)));
    }
    return node;
  }

  // Only same-site paths and http(s) links; a "javascript:" URL typed into a field never becomes a link.
  function safeHref(value) {
    const text = String(value);
    if (text.startsWith("/") || text.startsWith("?") || text.startsWith("#")) return text;
    try {
      const url = new URL(text);
      return url.protocol === "http:" || url.protocol === "https:" ? text : "#";
    } catch (_e) {
      return "#";
    }
  }

  function clear(node) {
    while (node.firstChild) node.removeChild(node.firstChild);
    return node;
  }

  function flash(message, kind = "error") {
    const box = document.getElementById("flash");
    if (!box) return;
    box.textContent = message;
    box.className = `flash ${kind}`;
    box.hidden = !message;
  }

  // Calls fn now and then every `ms` while the tab is visible; returns a stop function.
  function poll(fn, ms) {
    let timer = null;
    let stopped = false;
    const live = document.getElementById("live");
    const tick = async () => {
      if (stopped) return;
      if (document.visibilityState === "visible") {
        try {
          await fn();
          if (live) live.className = "live ok";
        } catch (err) {
          if (live) live.className = "live error";
          flash(err.message || String(err));
        }
      }
      if (!stopped) timer = setTimeout(tick, ms);
    };
    tick();
    return () => {
      stopped = true;
      if (timer) clearTimeout(timer);
      if (live) live.className = "live";
    };
  }

  function fmtNumber(value, digits = 3) {
    if (value === null || value === undefined || value === "") return "";
    if (typeof value === "string") return value; // "NaN", "Infinity" as the API spells them
    if (!Number.isFinite(value)) return String(value);
    const abs = Math.abs(value);
    if (abs !== 0 && (abs >= 1e6 || abs < 1e-3)) return value.toExponential(2);
    if (Number.isInteger(value)) return value.toLocaleString("en-US");
    return Number(value.toPrecision(digits + 1)).toString();
  }

  function fmtSteps(value) {
    if (value === null || value === undefined) return "";
    if (value >= 1e6) return `${(value / 1e6).toFixed(value >= 1e7 ? 0 : 1)}M`;
    if (value >= 1e3) return `${(value / 1e3).toFixed(value >= 1e4 ? 0 : 1)}k`;
    return String(value);
  }

  // Labels for a set of steps that can be told apart: the compact form ("4.0k") while no two steps share
  // one, every step written in full ("4,000", "4,024") as soon as two would read the same.
  function fmtStepsDistinct(values) {
    const compact = values.map(fmtSteps);
    const steps = new Set(values.filter((v) => v !== null && v !== undefined));
    const labels = new Set(compact.filter((v) => v !== ""));
    if (labels.size === steps.size) return compact;
    return values.map((v) => (v === null || v === undefined ? "" : Number(v).toLocaleString("en-US")));
  }

  function fmtDuration(seconds) {
    if (seconds === null || seconds === undefined || !Number.isFinite(seconds)) return "";
    if (seconds < 60) return `${seconds.toFixed(seconds < 10 ? 1 : 0)} s`;
    if (seconds < 3600) return `${(seconds / 60).toFixed(1)} min`;
    return `${(seconds / 3600).toFixed(2)} h`;
  }

  function parseTime(value) {
    if (!value) return null;
    // The API sends ISO times; a time without a zone is UTC.
    const text = /[zZ]|[+-]\d\d:?\d\d$/.test(value) ? value : `${value}Z`;
    const t = Date.parse(text);
    return Number.isNaN(t) ? null : t;
  }

  function fmtAgo(value) {
    const t = parseTime(value);
    if (t === null) return "";
    const s = Math.max(0, (Date.now() - t) / 1000);
    if (s < 60) return `${Math.round(s)} s ago`;
    if (s < 3600) return `${Math.round(s / 60)} min ago`;
    if (s < 86400) return `${(s / 3600).toFixed(1)} h ago`;
    return new Date(t).toISOString().slice(0, 16).replace("T", " ");
  }

  function fmtTime(value) {
    const t = parseTime(value);
    return t === null ? "" : new Date(t).toLocaleString();
  }

  function statusBadge(status) {
    return el("span", { class: `badge status-${String(status || "unknown").replace(/[^a-z_]/g, "")}`, text: status || "?" });
  }

  function severityBadge(severity) {
    return el("span", { class: `badge severity-${String(severity || "").replace(/[^a-z]/g, "")}`, text: severity || "?" });
  }

  // A list endpoint may answer a bare list or an object holding one; both are accepted.
  function items(payload, ...names) {
    if (Array.isArray(payload)) return payload;
    for (const name of [...names, "items", "results"]) {
      if (payload && Array.isArray(payload[name])) return payload[name];
    }
    return [];
  }

  function numeric(value) {
    if (typeof value === "number") return value;
    if (value === "NaN") return NaN;
    if (value === "Infinity") return Infinity;
    if (value === "-Infinity") return -Infinity;
    return value === null || value === undefined ? null : Number(value);
  }

  const plotlyConfig = { displaylogo: false, responsive: true, modeBarButtonsToRemove: ["lasso2d", "select2d"] };

  // Plotly renders trace names, titles, annotations and hover labels as its own small markup language
  // (<b>, <br>, <a href>…): every user-typed string handed to it goes through this first.
  function plotlyText(text) {
    return String(text).replace(/&/g, "&amp;").replace(/</g, "&lt;").replace(/>/g, "&gt;");
  }

  function plotlyLayout(extra = {}) {
    return {
      margin: { l: 56, r: 16, t: 28, b: 44 },
      font: { family: "system-ui, sans-serif", size: 12 },
      hovermode: "x unified",
      paper_bgcolor: "rgba(0,0,0,0)",
      plot_bgcolor: "#fff",
      xaxis: { gridcolor: "#eee", zeroline: false },
      yaxis: { gridcolor: "#eee", zeroline: false },
      legend: { orientation: "h", y: -0.2 },
      ...extra,
    };
  }

  const PALETTE = ["#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#17becf", "#8c564b", "#e377c2", "#7f7f7f", "#bcbd22"];

  function rgba(hex, alpha) {
    const n = parseInt(hex.slice(1), 16);
    return `rgba(${(n >> 16) & 255},${(n >> 8) & 255},${n & 255},${alpha})`;
  }

  // --- token dialog ---
  let tokenResolve = null;

  function updateTokenButton() {
    const button = document.getElementById("token-button");
    if (!button) return;
    const has = Boolean(getToken());
    button.textContent = has ? "API token ✓" : "API token";
    button.title = has ? "a token is saved in this browser (localStorage)" : "no token saved: writes will ask for one";
  }

  function askToken(reason = "") {
    const dialog = document.getElementById("token-dialog");
    if (!dialog) return Promise.resolve(false);
    document.getElementById("token-input").value = getToken();
    document.getElementById("token-state").textContent =
      reason || (getToken() ? "A token is saved in this browser." : "No token saved yet.");
    if (!dialog.open) dialog.showModal();
    return new Promise((resolve) => {
      tokenResolve = resolve;
    });
  }

  function closeToken(result) {
    const dialog = document.getElementById("token-dialog");
    if (dialog && dialog.open) dialog.close();
    if (tokenResolve) tokenResolve(result);
    tokenResolve = null;
  }

  function installTokenDialog() {
    const button = document.getElementById("token-button");
    if (!button) return;
    updateTokenButton();
    button.addEventListener("click", () => askToken());
    document.getElementById("token-form").addEventListener("submit", (event) => {
      event.preventDefault();
      setToken(document.getElementById("token-input").value.trim());
      closeToken(Boolean(getToken()));
    });
    document.getElementById("token-cancel").addEventListener("click", () => closeToken(false));
    document.getElementById("token-forget").addEventListener("click", () => {
      setToken("");
      closeToken(false);
    });
    document.getElementById("token-dialog").addEventListener("cancel", () => closeToken(false));
  }

  document.addEventListener("DOMContentLoaded", installTokenDialog);

  return {
    ApiError, request, write, el, clear, flash, poll, items, numeric, safeHref,
    fmtNumber, fmtSteps, fmtStepsDistinct, fmtDuration, fmtAgo, fmtTime, parseTime, statusBadge, severityBadge,
    plotlyConfig, plotlyLayout, plotlyText, PALETTE, rgba, getToken, setToken, askToken,
  };
})();
