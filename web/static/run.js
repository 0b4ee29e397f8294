// Run page: every logged series as a live chart (grouped by prefix), alerts as markers at their onset,
// checkpoints, the job's events and error tail, and the config. All numbers come from the API.
"use strict";

(() => {
  const { el, clear, request, write, poll, items, numeric, fmtNumber, fmtSteps, fmtStepsDistinct, fmtTime, fmtAgo,
    statusBadge, severityBadge, flash, plotlyConfig, plotlyLayout, plotlyText, rgba } = Canary;
  const runId = Number(document.body.dataset.runId);
  const MAX_POINTS = 1000;
  const PREFIX_ORDER = ["eval", "train", "losses", "time", "charts", "rollout"];
  const ROLLOUT = "time/rollout_time";
  const UPDATE = "time/update_time";
  // A crashed run (a silent script) is watched too: it is running again as soon as it logs.
  const ACTIVE = new Set(["queued", "running", "stopping", "crashed"]);
  const params = new URLSearchParams(location.search);
  const focus = { step: params.has("at") ? Number(params.get("at")) : null, key: params.get("key") };
  const xSelect = document.getElementById("x-axis");
  const smoothing = document.getElementById("smoothing");
  const keyFilter = document.getElementById("key-filter");
  if (["step", "train_time", "wall_time"].includes(params.get("x"))) xSelect.value = params.get("x");

  let run = null;
  let keys = [];
  let series = {};
  let alerts = [];
  let checkpoints = [];
  let focused = false;
  let stopPolling = null;

  // Accepts the series as columns ({x, min, max, last}) or as a list of bucket objects.
  function normalize(payload) {
    const nested = payload && [payload.buckets, payload.points, payload.data].find((v) => v && typeof v === "object");
    const src = nested || payload;
    const out = { x: [], min: [], max: [], last: [], step: null };
    if (Array.isArray(src)) {
      for (const p of src) {
        out.x.push(numeric(p.x));
        out.last.push(numeric(p.last ?? p.value));
        out.min.push(numeric(p.min ?? p.last ?? p.value));
        out.max.push(numeric(p.max ?? p.last ?? p.value));
      }
    } else if (src && Array.isArray(src.x)) {
      out.x = src.x.map(numeric);
      out.last = (src.last || src.value || src.values || []).map(numeric);
      out.min = (src.min || out.last).map(numeric);
      out.max = (src.max || out.last).map(numeric);
      if (Array.isArray(src.step)) out.step = src.step.map(numeric);
    }
    return out;
  }

  function keyName(k) {
    return typeof k === "string" ? k : k.key || k.name;
  }

  function prefixOf(key) {
    const i = key.indexOf("/");
    return i > 0 ? key.slice(0, i) : "other";
  }

  // Linear interpolation of y(x) at t, inside the data only (NaN outside: never extrapolated).
  function interp(xs, ys, t) {
    if (!xs.length || t < xs[0] || t > xs[xs.length - 1]) return NaN;
    let lo = 0;
    let hi = xs.length - 1;
    while (hi - lo > 1) {
      const mid = (lo + hi) >> 1;
      if (xs[mid] <= t) lo = mid;
      else hi = mid;
    }
    if (xs[hi] === xs[lo]) return ys[lo];
    return ys[lo] + ((ys[hi] - ys[lo]) * (t - xs[lo])) / (xs[hi] - xs[lo]);
  }

  // TensorBoard-style debiased exponential moving average over the points in order, written as a running
  // weighted mean (m += (v - m)·(1 - w)/(1 - wⁿ)). It is the same curve as acc/(1 - wⁿ), but a constant comes
  // out as that constant exactly, where the division left floating error (200 drawn as 199.99999999999997).
  function smooth(values, weight) {
    if (!weight) return values;
    let mean = 0;
    let count = 0;
    return values.map((v) => {
      if (v === null || !Number.isFinite(v)) return v;
      count += 1;
      mean += (v - mean) * ((1 - weight) / (1 - weight ** count));
      return mean;
    });
  }

  // The value of a series that never changes, or null. Plotly draws a flat line on an axis of ±1 around it,
  // where 0.001 reads as 0, so a constant gets a range of its own.
  function constantValue(s) {
    let lo = Infinity;
    let hi = -Infinity;
    for (const column of [s.min, s.max]) {
      for (const v of column) {
        if (!Number.isFinite(v)) continue;
        if (v < lo) lo = v;
        if (v > hi) hi = v;
      }
    }
    return lo === hi ? lo : null;
  }

  function constantRange(value) {
    const pad = value === 0 ? 1 : Math.abs(value) * 0.1;
    return [value - pad, value + pad];
  }

  async function fetchSeries(key, x) {
    const q = new URLSearchParams({ key, x, max_points: String(MAX_POINTS) });
    return normalize(await request(`/api/runs/${runId}/metrics?${q}`));
  }

  async function loadSeries() {
    const axis = xSelect.value;
    const names = keys.map(keyName);
    if (axis === "train_time" && !(names.includes(ROLLOUT) && names.includes(UPDATE))) {
      flash("This run logs no time/rollout_time and time/update_time, so it has no training-time axis; showing env steps.", "info");
      xSelect.value = "step";
    }
    const loaded = await Promise.all(names.map((k) => fetchSeries(k, xSelect.value)));
    const next = {};
    names.forEach((k, i) => (next[k] = loaded[i]));
    // Alert onsets are steps; each chart maps them onto its x axis through the steps the API sent with it.
    series = next;
  }

  function stepToX(key, step) {
    const s = series[key];
    if (xSelect.value === "step") return step;
    if (!s || !s.step || !s.step.length) return NaN;
    return interp(s.step, s.x, step);
  }

  function alertKeys(alert) {
    const found = new Set();
    const ev = alert.evidence || {};
    for (const candidate of [alert.key, ev.key, ...(Array.isArray(ev.keys) ? ev.keys : [])]) {
      if (typeof candidate === "string") found.add(candidate);
    }
    for (const [k, v] of Object.entries(ev)) {
      if (series[k]) found.add(k);
      if (typeof v === "string" && series[v]) found.add(v);
    }
    return found;
  }

  // Marker labels: at most this many rows at the top of a chart, each label cut to this many characters
  // (the whole text is in its hover). Labels that find no free row fold into their left neighbour as "+N".
  const LABEL_ROWS = 3;
  const LABEL_CHARS = 18;
  const LABEL_PX_PER_CHAR = 6; // 10 px system-ui, a little generous so estimates err towards a gap
  const LABEL_ROW_PX = 16;

  function shortLabel(text) {
    return text.length > LABEL_CHARS ? `${text.slice(0, LABEL_CHARS - 1)}…` : text;
  }

  // Places the labels of markers along the top of a plot `width` px wide whose x axis spans lo..hi: each in the
  // first row where it overlaps no other label, else folded into the label placed just before it.
  function layoutLabels(labels, lo, hi, width) {
    const span = hi > lo ? hi - lo : 1;
    const rowEnds = Array(LABEL_ROWS).fill(-Infinity);
    const placed = [];
    const widthOf = (p) => (p.text.length + (p.folded.length ? ` +${p.folded.length}`.length : 0)) * LABEL_PX_PER_CHAR + 6;
    for (const label of [...labels].sort((a, b) => a.x - b.x)) {
      const px = ((label.x - lo) / span) * width;
      const entry = { ...label, text: shortLabel(label.text), folded: [], px, row: 0, right: false };
      const w = widthOf(entry);
      entry.right = px + w > width && px - w >= 0;
      const start = entry.right ? px - w : px;
      const row = rowEnds.findIndex((end) => end + 4 <= start);
      if (row >= 0 || !placed.length) {
        entry.row = Math.max(row, 0);
        rowEnds[entry.row] = start + w;
        placed.push(entry);
        continue;
      }
      const host = placed[placed.length - 1];
      host.folded.push(label);
      rowEnds[host.row] = (host.right ? host.px - widthOf(host) : host.px) + widthOf(host);
    }
    return placed;
  }

  function markers(key, width) {
    const shapes = [];
    const labels = [];
    const add = (step, color, text, hover, dash, name) => {
      const x = stepToX(key, step);
      if (x === null || !Number.isFinite(x)) return;
      const xv = xSelect.value === "wall_time" ? new Date(x * 1000).toISOString() : x;
      shapes.push({ type: "line", name, xref: "x", yref: "paper", x0: xv, x1: xv, y0: 0, y1: 1,
        line: { color, width: 1.5, dash } });
      labels.push({ x, xv, color, text, hover });
    };
    for (const alert of alerts) {
      const concerned = alertKeys(alert);
      if (concerned.size && !concerned.has(key)) continue;
      const color = alert.severity === "critical" ? "#c62828" : "#ef6c00";
      const onset = Number(alert.onset_step);
      add(onset, color, String(alert.signature), `${alert.signature} · ${alert.severity} · onset at step ${onset.toLocaleString("en-US")}`, "dash", "alert");
    }
    if (focus.step !== null && (!focus.key || focus.key === key)) {
      add(focus.step, "#6a1b9a", "onset", `onset at step ${focus.step.toLocaleString("en-US")}`, "dot", "focus");
    }
    let lo = Infinity;
    let hi = -Infinity;
    for (const x of [...series[key].x, ...labels.map((l) => l.x)]) {
      if (!Number.isFinite(x)) continue;
      if (x < lo) lo = x;
      if (x > hi) hi = x;
    }
    // Signatures and hovers are user-visible text that Plotly reads as its own markup: escaped.
    const annotations = layoutLabels(labels, lo, hi, width).map((p) => ({
      x: p.xv, y: 1, xref: "x", yref: "paper", yanchor: "top", xanchor: p.right ? "right" : "left",
      yshift: -p.row * LABEL_ROW_PX, showarrow: false, font: { size: 10, color: p.color },
      bgcolor: "rgba(255,255,255,0.85)",
      text: plotlyText(p.folded.length ? `${p.text} +${p.folded.length}` : p.text),
      hovertext: [p, ...p.folded].map((l) => plotlyText(l.hover)).join("<br>"),
      hoverlabel: { bgcolor: "#fff", bordercolor: p.color, font: { color: "#1d2330", size: 11 } },
    }));
    return { shapes, annotations };
  }

  // One trace of markers on the line, at each checkpoint's step, naming that step in full on hover.
  function checkpointTrace(key) {
    const s = series[key];
    const out = { x: [], y: [], text: [] };
    for (const c of checkpoints) {
      const x = stepToX(key, c.step);
      const y = interp(s.x, s.last, x);
      if (!Number.isFinite(x) || !Number.isFinite(y)) continue;
      out.x.push(x);
      out.y.push(y);
      out.text.push(`checkpoint at step ${Number(c.step).toLocaleString("en-US")}${c.healthy === false ? " (unhealthy)" : ""}`);
    }
    if (!out.x.length) return null;
    return { x: xValues(out.x), y: out.y, text: out.text, mode: "markers", name: "checkpoints", showlegend: false,
      marker: { symbol: "diamond", size: 7, color: "#fff", line: { color: "#374151", width: 1.2 } },
      hovertemplate: "%{text}<extra></extra>", meta: { kind: "checkpoints" } };
  }

  function xValues(xs) {
    return xSelect.value === "wall_time" ? xs.map((x) => (Number.isFinite(x) ? new Date(x * 1000).toISOString() : null)) : xs;
  }

  function chartFor(key, width) {
    const s = series[key];
    const color = "#1f77b4";
    const xs = xValues(s.x);
    const weight = Number(smoothing.value);
    const traces = [
      { x: xs, y: s.max.map((v) => (Number.isFinite(v) ? v : null)), mode: "lines", line: { width: 0 }, hoverinfo: "skip", showlegend: false, name: "max" },
      { x: xs, y: s.min.map((v) => (Number.isFinite(v) ? v : null)), mode: "lines", line: { width: 0 }, fill: "tonexty",
        fillcolor: rgba(color, 0.15), hoverinfo: "skip", showlegend: false, name: "min" },
    ];
    if (weight > 0) {
      traces.push({ x: xs, y: s.last, mode: "lines", line: { color: rgba(color, 0.3), width: 1 }, name: "raw", showlegend: false, hoverinfo: "skip" });
    }
    // The name shows in the hover label: a key like "<b>x" must read as typed, not as markup; shown whole,
    // since Plotly's 15-character cut would count (and could split) the escapes.
    const marks = checkpointTrace(key);
    if (marks) traces.push(marks);
    traces.push({ x: xs, y: smooth(s.last, weight), mode: "lines", line: { color, width: 1.6 }, name: plotlyText(key),
      hoverlabel: { namelength: -1 }, showlegend: false });
    const margin = { l: 56, r: 12, t: 30, b: 40 };
    const { shapes, annotations } = markers(key, Math.max(100, width - margin.l - margin.r));
    const constant = constantValue(s);
    const yaxis = { gridcolor: "#eee", zeroline: false };
    if (constant !== null) Object.assign(yaxis, { range: constantRange(constant), autorange: false });
    const layout = plotlyLayout({
      height: 240, title: { text: plotlyText(key), font: { size: 13 }, x: 0.02 }, shapes, annotations,
      xaxis: { gridcolor: "#eee", type: xSelect.value === "wall_time" ? "date" : "linear",
        title: { text: { step: "env steps", train_time: "training seconds", wall_time: "" }[xSelect.value], font: { size: 11 } } },
      yaxis, margin, hovermode: "closest",
    });
    return { traces, layout };
  }

  function renderCharts() {
    const root = document.getElementById("charts");
    const filter = keyFilter.value.trim();
    const names = keys.map(keyName).filter((k) => series[k] && (!filter || k.includes(filter)));
    document.getElementById("charts-empty").hidden = keys.length > 0;
    const byPrefix = new Map();
    for (const k of names) {
      const p = prefixOf(k);
      if (!byPrefix.has(p)) byPrefix.set(p, []);
      byPrefix.get(p).push(k);
    }
    const order = [...byPrefix.keys()].sort((a, b) => {
      const ia = PREFIX_ORDER.indexOf(a);
      const ib = PREFIX_ORDER.indexOf(b);
      return (ia < 0 ? 99 : ia) - (ib < 0 ? 99 : ib) || a.localeCompare(b);
    });
    const wanted = new Set(names);
    for (const node of root.querySelectorAll(".chart[data-key]")) {
      if (!wanted.has(node.dataset.key)) {
        Plotly.purge(node);
        node.parentElement.remove();
      }
    }
    for (const prefix of order) {
      let section = root.querySelector(`section[data-prefix="${CSS.escape(prefix)}"]`);
      if (!section) {
        section = el("section", { class: "chart-group", dataset: { prefix } }, el("h2", { text: `${prefix}/` }), el("div", { class: "chart-grid" }));
        root.append(section);
      }
      const grid = section.querySelector(".chart-grid");
      for (const key of byPrefix.get(prefix).sort()) {
        let node = grid.querySelector(`.chart[data-key="${CSS.escape(key)}"]`);
        if (!node) {
          node = el("div", { class: "chart", dataset: { key } });
          grid.append(el("div", { class: "chart-cell" }, node));
        }
        const { traces, layout } = chartFor(key, node.clientWidth);
        Plotly.react(node, traces, layout, plotlyConfig);
      }
    }
    for (const section of root.querySelectorAll("section.chart-group")) {
      if (!section.querySelector(".chart")) section.remove();
    }
    if (!focused && focus.step !== null) {
      focused = true;
      const target = (focus.key && root.querySelector(`.chart[data-key="${CSS.escape(focus.key)}"]`)) || document.getElementById("alerts");
      if (target) target.scrollIntoView({ block: "center" });
    }
  }

  function renderHeader() {
    document.title = `${run.name || `Run ${run.id}`} · Canary`;
    document.getElementById("run-name").textContent = run.name || `Run ${run.id}`;
    clear(document.getElementById("run-status")).append(statusBadge(run.status));
    const facts = [
      ["id", run.id], ["project", run.project], ["group", run.group], ["algo", run.algo], ["env", run.env_id],
      ["seed", run.seed], ["tags", (run.tags || []).join(", ")],
      ["progress", run.total_timesteps ? `${fmtSteps(run.last_step || 0)} / ${fmtSteps(run.total_timesteps)} steps` : fmtSteps(run.last_step)],
      ["created", fmtTime(run.created_at)], ["started", fmtTime(run.started_at)], ["finished", fmtTime(run.finished_at)],
      ["source", run.source],
    ];
    const dl = clear(document.getElementById("run-facts"));
    for (const [name, value] of facts) {
      if (value === null || value === undefined || value === "") continue;
      dl.append(el("div", {}, el("dt", { text: name }), el("dd", { text: String(value) })));
    }
    const summary = run.summary || {};
    for (const [k, v] of Object.entries(summary).slice(0, 12)) {
      dl.append(el("div", {}, el("dt", { text: k }), el("dd", { text: typeof v === "object" ? JSON.stringify(v) : fmtNumber(numeric(v)) })));
    }
    document.getElementById("run-config").textContent = JSON.stringify(run.config || {}, null, 2);
    const active = ACTIVE.has(run.status) && run.job_id;
    document.getElementById("run-cancel").hidden = !active;
    document.getElementById("run-stop").hidden = !(active && run.status === "running");
  }

  function renderAlerts() {
    const root = clear(document.getElementById("run-alerts"));
    if (!alerts.length) {
      root.append(el("p", { class: "muted", text: "No collapse alerts on this run." }));
      return;
    }
    const onsets = fmtStepsDistinct(alerts.map((a) => a.onset_step));
    const detected = fmtStepsDistinct(alerts.map((a) => a.detected_step));
    const rows = alerts.map((a, i) => el("tr", {},
      el("td", {}, severityBadge(a.severity)),
      el("td", { text: a.signature }),
      el("td", { class: "num" }, el("a", { href: `?at=${a.onset_step}&x=${xSelect.value}`, text: onsets[i], title: `onset at step ${a.onset_step}` })),
      el("td", { class: "num", text: detected[i], title: `detected at step ${a.detected_step}` }),
      el("td", { class: "advice", text: a.advice || "" }),
      el("td", {}, el("details", {}, el("summary", { text: "evidence" }), el("pre", { text: JSON.stringify(a.evidence || {}, null, 2) }))),
    ));
    root.append(el("table", { class: "data" },
      el("thead", {}, el("tr", {}, ...["severity", "signature", "onset", "detected", "advice", ""].map((h) => el("th", { text: h })))),
      el("tbody", {}, rows)));
  }

  function renderCheckpoints(list) {
    const root = clear(document.getElementById("run-checkpoints"));
    if (!list.length) {
      root.append(el("p", { class: "muted", text: "No checkpoints." }));
      return;
    }
    const steps = fmtStepsDistinct(list.map((c) => c.step));
    const rows = list.map((c, i) => el("tr", { class: c.deleted_at ? "muted" : "" },
      el("td", { class: "num step", text: steps[i], title: `step ${c.step}` }),
      el("td", { text: c.healthy === false ? "unhealthy" : "healthy" }),
      el("td", { text: c.kept_reason || (c.deleted_at ? "deleted" : "") }),
      el("td", { text: Object.entries(c.metrics || {}).slice(0, 3).map(([k, v]) => `${k}=${fmtNumber(numeric(v))}`).join("  ") }),
      el("td", { text: fmtAgo(c.created_at) }),
    ));
    root.append(el("table", { class: "data" },
      el("thead", {}, el("tr", {}, ...["step", "health", "kept", "metrics", "saved"].map((h) => el("th", { text: h })))),
      el("tbody", {}, rows)));
  }

  // Starting a viewer costs the server a process and CPU, so it is an authorized POST, never a plain link.
  async function openViewer(recording) {
    // Opened now, inside the click: a window opened after the request's await would be blocked as a popup.
    const win = window.open("", "_blank");
    try {
      const answer = await write(recording.viewer, {});
      if (!win) throw new Error(`the browser blocked the viewer's window; it is at ${answer.url}`);
      win.opener = null;
      win.location.href = answer.url;
    } catch (err) {
      if (win) win.close();
      flash(`Cannot open the viewer: ${err.message}`);
    }
  }

  // Evaluation recordings (.rrd): open in Rerun's web viewer, served by the Canary machine on 127.0.0.1,
  // or download for the desktop viewer (`rerun FILE`).
  function renderRecordings(list) {
    const root = clear(document.getElementById("run-recordings"));
    if (!list.length) {
      root.append(el("p", { class: "muted", text: "No recordings (set eval.record: true to record evaluation episodes)." }));
      return;
    }
    const rows = list.map((r) => el("tr", {},
      el("td", { class: "num", text: r.step === null || r.step === undefined ? "" : fmtSteps(r.step) }),
      el("td", { text: r.reason || "" }),
      el("td", { text: Object.entries(r.metrics || {}).slice(0, 2).map(([k, v]) => `${k}=${fmtNumber(numeric(v))}`).join("  ") }),
      el("td", { class: "num", text: `${(r.bytes / 1e6).toFixed(1)} MB` }),
      el("td", {},
        el("button", { type: "button", class: "small open-viewer", text: "open in viewer", onclick: () => openViewer(r) }), " · ",
        el("a", { href: r.download, download: r.name, text: "download" })),
    ));
    root.append(el("table", { class: "data" },
      el("thead", {}, el("tr", {}, ...["step", "reason", "metrics", "size", ""].map((h) => el("th", { text: h })))),
      el("tbody", {}, rows)));
  }

  function renderJob(job) {
    const root = clear(document.getElementById("run-job"));
    if (!job) {
      root.append(el("p", { class: "muted", text: "No job: this run was logged from outside (SDK or import)." }));
      return;
    }
    root.append(el("p", {}, `job ${job.id} `, statusBadge(job.status), ` · attempt ${job.attempts} of ${job.max_attempts}`,
      job.worker_id ? ` · worker ${job.worker_id}` : "", job.rollbacks ? ` · ${job.rollbacks} rollback(s)` : ""));
    const events = (job.events || []).map((e) => el("tr", {},
      el("td", { text: fmtTime(e.at) }),
      el("td", { text: `${e.from_status || "·"} → ${e.to_status}` }),
      el("td", { text: e.reason || "" }),
    ));
    if (events.length) {
      root.append(el("table", { class: "data compact" },
        el("thead", {}, el("tr", {}, el("th", { text: "when" }), el("th", { text: "transition" }), el("th", { text: "reason" }))),
        el("tbody", {}, events)));
    }
    const tail = job.error_tail || job.error;
    if (tail) root.append(el("h3", { text: "Error tail" }), el("pre", { class: "error-tail", text: tail }));
  }

  async function load() {
    run = await request(`/api/runs/${runId}`);
    renderHeader();
    const [keyPayload, alertPayload, ckptPayload, recPayload] = await Promise.all([
      request(`/api/runs/${runId}/metrics/keys`),
      request(`/api/runs/${runId}/alerts`),
      request(`/api/runs/${runId}/checkpoints`).catch(() => []),
      request(`/api/runs/${runId}/recordings`).catch(() => ({ recordings: [] })),
    ]);
    keys = items(keyPayload, "keys");
    alerts = items(alertPayload, "alerts");
    const checkpointList = items(ckptPayload, "checkpoints");
    checkpoints = checkpointList.filter((c) => !c.deleted_at);
    await loadSeries();
    renderCharts();
    renderAlerts();
    renderCheckpoints(checkpointList);
    renderRecordings(items(recPayload, "recordings"));
    renderJob(run.job_id ? await request(`/api/jobs/${run.job_id}`) : null);
    if (!ACTIVE.has(run.status) && stopPolling) {
      // A finished run changes no more; one last refresh was enough.
      stopPolling();
      stopPolling = null;
    }
  }

  async function act(path, what) {
    if (!confirm(`${what} run ${run.name || run.id}?`)) return;
    try {
      await write(path, {});
      flash(`${what} requested; the worker acts on its next heartbeat.`, "info");
      await load();
    } catch (err) {
      flash(err.message);
    }
  }

  document.getElementById("run-cancel").addEventListener("click", () => act(`/api/jobs/${run.job_id}/cancel`, "Cancel"));
  document.getElementById("run-stop").addEventListener("click", () => act(`/api/jobs/${run.job_id}/stop`, "Stop"));
  xSelect.addEventListener("change", async () => {
    const q = new URLSearchParams(location.search);
    q.set("x", xSelect.value);
    history.replaceState(null, "", `?${q}`);
    for (const node of document.querySelectorAll("#charts .chart")) Plotly.purge(node);
    clear(document.getElementById("charts"));
    await loadSeries();
    renderCharts();
  });
  smoothing.addEventListener("input", () => {
    document.getElementById("smoothing-value").textContent = smoothing.value;
    renderCharts();
  });
  keyFilter.addEventListener("input", renderCharts);

  stopPolling = poll(load, 4000);
})();
