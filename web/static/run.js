// Run page: a header led by the run's return or success, every logged series as a live chart (grouped by
// prefix, returns and success first, constant series folded away), alerts and checkpoints as markers, the
// job's events and error tail, and the config as a table. All numbers come from the API.
"use strict";

(() => {
  const { el, clear, request, write, poll, items, numeric, fmtNumber, fmtSteps, fmtStepsDistinct, fmtTime, fmtAgo,
    fmtDuration, parseTime, statusBadge, severityBadge, flash, plotlyConfig, plotlyLayout, plotlyText, rgba } = Canary;
  const { smooth, constantValue, constantRange, layoutLabels, LABEL_ROW_PX, flatten, fmtExact, fmtPlain } = RunCharts;
  const { byRank, orderPrefixes, headlineKeys, unitOf, isFraction, fmtValue, hoverValue } = MetricNames;
  const runId = Number(document.body.dataset.runId);
  const MAX_POINTS = 1000;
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
  let keyMeta = new Map(); // key -> its summary from /metrics/keys (count, min, max, last value…)
  const chartOptions = new Map(); // key -> {log, min, max}: what the user set on that chart
  let otherConfig = null; // {id, name, config} of the run the config is diffed against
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
    // A folded constant is not fetched until its fold is opened.
    const wanted = names.filter((k) => !isConstant(k) || foldIsOpen());
    const loaded = await Promise.all(wanted.map((k) => fetchSeries(k, xSelect.value)));
    const next = {};
    wanted.forEach((k, i) => (next[k] = loaded[i]));
    // Alert onsets are steps; each chart maps them onto its x axis through the steps the API sent with it.
    series = next;
  }

  // A series that never changed (at least two points, no NaN, min = max): folded away with its value shown.
  function isConstant(key) {
    const m = keyMeta.get(key);
    if (!m || m.count < 2 || m.nan_count) return false;
    const lo = numeric(m.min);
    return Number.isFinite(lo) && lo === numeric(m.max);
  }

  function foldIsOpen() {
    const fold = document.querySelector("#charts details.constant-series");
    return Boolean(fold && fold.open);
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

  const X_HOVER = { step: "step %{x:,}", train_time: "%{x:.1f} s of training", wall_time: "%{x}" };

  // The y axis a chart's options ask for: log or linear, and a range from the user (either end may be left to
  // the data) or, for a constant series, one around its value.
  function yAxisFor(key, s) {
    const opts = chartOptions.get(key) || {};
    const log = Boolean(opts.log);
    const unit = isFraction(key) ? "" : unitOf(key);
    const axis = { gridcolor: "#eee", zeroline: false, type: log ? "log" : "linear",
      title: unit ? { text: unit, font: { size: 11 } } : undefined };
    const toAxis = (v) => (v === null || v === undefined ? null : log ? (v > 0 ? Math.log10(v) : null) : v);
    let lo = opts.min ?? null;
    let hi = opts.max ?? null;
    const constant = constantValue(s);
    if (lo === null && hi === null && constant !== null) [lo, hi] = constantRange(constant);
    lo = toAxis(lo);
    hi = toAxis(hi);
    if (lo !== null && hi !== null && lo < hi) Object.assign(axis, { range: [lo, hi], autorange: false });
    else if (lo !== null && hi === null) Object.assign(axis, { range: [lo, null], autorange: "max" });
    else if (lo === null && hi !== null) Object.assign(axis, { range: [null, hi], autorange: "min" });
    return axis;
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
    const marks = checkpointTrace(key);
    if (marks) traces.push(marks);
    // The hover names the series whole, then x and the value with their units. The name is the escaped key
    // (a key like "<b>x" reads as typed), put in through %{fullData.name} so that a "%{" in a key stays text.
    const value = hoverValue(key);
    const raw = isFraction(key) ? "%{customdata:.3~%}" : "%{customdata}";
    traces.push({ x: xs, y: smooth(s.last, weight), mode: "lines", line: { color, width: 1.6 }, name: plotlyText(key),
      customdata: weight > 0 ? s.last : undefined, showlegend: false,
      hovertemplate: `%{fullData.name}<br>${X_HOVER[xSelect.value]}<br>${weight > 0 ? `smoothed ${value} (raw ${raw})` : value}<extra></extra>` });
    const margin = { l: 56, r: 12, t: 30, b: 40 };
    const { shapes, annotations } = markers(key, Math.max(100, width - margin.l - margin.r));
    const layout = plotlyLayout({
      height: 240, title: { text: plotlyText(key), font: { size: 13 }, x: 0.02 }, shapes, annotations,
      xaxis: { gridcolor: "#eee", type: xSelect.value === "wall_time" ? "date" : "linear",
        title: { text: { step: "env steps", train_time: "training seconds", wall_time: "" }[xSelect.value], font: { size: 11 } } },
      yaxis: yAxisFor(key, s), margin, hovermode: "closest",
      // A poll redraws the chart: the user's zoom survives it, and changes with the x axis.
      uirevision: `${key} ${xSelect.value}`,
    });
    return { traces, layout };
  }

  function drawChart(node) {
    const { traces, layout } = chartFor(node.dataset.key, node.clientWidth);
    Plotly.react(node, traces, layout, plotlyConfig);
  }

  // Log scale and y range for one chart; the log switch is off for a series that reaches 0 or below.
  function chartTools(key, node) {
    const opts = chartOptions.get(key) || {};
    chartOptions.set(key, opts);
    const bound = (name) => el("input", { type: "number", step: "any", class: `y-${name}`, placeholder: name, "aria-label": `y ${name}`,
      oninput: (event) => {
        const v = event.target.value === "" ? null : Number(event.target.value);
        opts[name] = Number.isFinite(v) ? v : null;
        drawChart(node);
      } });
    const log = el("input", { type: "checkbox", class: "log-y", onchange: (event) => {
      opts.log = event.target.checked;
      drawChart(node);
    } });
    return el("div", { class: "chart-tools" }, el("label", { class: "log-label" }, log, " log y"),
      el("span", { class: "y-range" }, "y ", bound("min"), " – ", bound("max")));
  }

  function updateTools(key, cell) {
    const m = keyMeta.get(key);
    const lowest = m ? numeric(m.min) : NaN;
    const positive = Number.isFinite(lowest) && lowest > 0;
    const box = cell.querySelector("input.log-y");
    const opts = chartOptions.get(key);
    box.disabled = !positive;
    if (!positive && opts.log) {
      opts.log = false;
      box.checked = false;
    }
    box.parentElement.title = positive ? "logarithmic y axis" : `a log scale needs values above 0; the lowest is ${fmtNumber(lowest)}`;
  }

  // Draws the charts of `names` into `grid` in that order, making the cells that are missing.
  function drawInto(grid, names) {
    for (const key of names) {
      let node = grid.querySelector(`.chart[data-key="${CSS.escape(key)}"]`);
      if (!node) {
        node = el("div", { class: "chart", dataset: { key } });
        grid.append(el("div", { class: "chart-cell" }, node, chartTools(key, node)));
      } else {
        grid.append(node.parentElement); // keeps the order when a series moves rank
      }
      updateTools(key, node.parentElement);
      drawChart(node);
    }
  }

  function constantFold(root, constants) {
    let fold = root.querySelector("details.constant-series");
    if (!constants.length) {
      if (fold) {
        for (const node of fold.querySelectorAll(".chart")) Plotly.purge(node);
        fold.remove();
      }
      return null;
    }
    if (!fold) {
      fold = el("details", { class: "constant-series" }, el("summary", {}), el("ul", { class: "constant-list" }), el("div", { class: "chart-grid" }));
      fold.addEventListener("toggle", async () => {
        if (!fold.open) return;
        await loadSeries();
        renderCharts();
      });
    }
    root.append(fold); // always last, after the groups of series that move
    fold.querySelector("summary").textContent = `${constants.length} constant series (drawn when opened)`;
    clear(fold.querySelector("ul")).append(...constants.map((k) => el("li", { dataset: { key: k } },
      el("span", { class: "constant-key", text: k }), " = ", el("span", { class: "constant-value", text: fmtValue(k, numeric(keyMeta.get(k).min)) }))));
    return fold;
  }

  function renderCharts() {
    const root = document.getElementById("charts");
    const filter = keyFilter.value.trim();
    const all = keys.map(keyName).filter((k) => !filter || k.includes(filter));
    document.getElementById("charts-empty").hidden = keys.length > 0;
    const constants = all.filter(isConstant).sort(byRank);
    const names = all.filter((k) => !isConstant(k) && series[k]);
    const byPrefix = new Map();
    for (const k of names) {
      const p = prefixOf(k);
      if (!byPrefix.has(p)) byPrefix.set(p, []);
      byPrefix.get(p).push(k);
    }
    const wanted = new Set(names);
    const fold = constantFold(root, constants);
    const drawnConstants = fold && fold.open ? constants.filter((k) => series[k]) : [];
    for (const k of drawnConstants) wanted.add(k);
    for (const node of root.querySelectorAll(".chart[data-key]")) {
      const inFold = Boolean(node.closest("details.constant-series"));
      if (!wanted.has(node.dataset.key) || inFold !== isConstant(node.dataset.key)) {
        Plotly.purge(node);
        node.parentElement.remove();
      }
    }
    for (const prefix of orderPrefixes(byPrefix)) {
      let section = root.querySelector(`section[data-prefix="${CSS.escape(prefix)}"]`);
      if (!section) section = el("section", { class: "chart-group", dataset: { prefix } }, el("h2", { text: `${prefix}/` }), el("div", { class: "chart-grid" }));
      root.insertBefore(section, fold); // in rank order, before the fold (appended when there is none)
      drawInto(section.querySelector(".chart-grid"), byPrefix.get(prefix).sort(byRank));
    }
    for (const section of root.querySelectorAll("section.chart-group")) {
      if (!section.querySelector(".chart")) section.remove();
    }
    if (fold) drawInto(fold.querySelector(".chart-grid"), drawnConstants);
    if (!focused && focus.step !== null) {
      focused = true;
      const target = (focus.key && root.querySelector(`.chart[data-key="${CSS.escape(focus.key)}"]`)) || document.getElementById("alerts");
      if (target) target.scrollIntoView({ block: "center" });
    }
  }

  // The run's return or success first, large, with the step it was logged at and its best; then a few others.
  function renderHeadline() {
    const root = clear(document.getElementById("run-headline"));
    const picks = headlineKeys(keys.map(keyName)).filter((k) => keyMeta.has(k));
    root.hidden = !picks.length;
    picks.forEach((key, i) => {
      const m = keyMeta.get(key);
      const last = numeric(m.last_value);
      const best = numeric(m.max);
      const sub = [`at step ${Number(m.last_step).toLocaleString("en-US")}`];
      // "best" is the highest: true of returns and success rates, the only series that are ranked first.
      if (!isConstant(key) && /success|return|ep_rew/.test(key) && Number.isFinite(best)) sub.push(`best ${fmtValue(key, best)}`);
      root.append(el("div", { class: i === 0 ? "metric lead" : "metric", dataset: { key } },
        el("span", { class: "metric-name", text: key }),
        el("span", { class: "metric-value", text: fmtValue(key, last) }),
        el("span", { class: "metric-sub", text: sub.join(" · ") })));
    });
  }

  function progressText() {
    const done = Number(run.last_step || 0);
    if (!run.total_timesteps) return run.last_step === null || run.last_step === undefined ? "" : `${done.toLocaleString("en-US")} env steps`;
    const total = Number(run.total_timesteps);
    return `${done.toLocaleString("en-US")} of ${total.toLocaleString("en-US")} env steps (${Math.round((100 * done) / total)}%)`;
  }

  function durationText() {
    const start = parseTime(run.started_at);
    const end = parseTime(run.finished_at) ?? parseTime(run.last_seen_at);
    if (start === null || end === null || end < start) return "";
    return fmtDuration((end - start) / 1000);
  }

  function renderHeader() {
    document.title = `${run.name || `Run ${run.id}`} · Canary`;
    document.getElementById("run-name").textContent = run.name || `Run ${run.id}`;
    clear(document.getElementById("run-status")).append(statusBadge(run.status));
    const facts = [
      ["algo", run.algo], ["env", run.env_id], ["seed", run.seed], ["progress", progressText()],
      [run.finished_at ? "ran for" : "running for", durationText()],
      ["group", run.group], ["project", run.project],
      ["started", fmtTime(run.started_at)], ["finished", fmtTime(run.finished_at)], ["source", run.source], ["id", run.id],
    ];
    const dl = clear(document.getElementById("run-facts"));
    for (const [name, value] of facts) {
      if (value === null || value === undefined || value === "") continue;
      dl.append(el("div", {}, el("dt", { text: name }), el("dd", { text: String(value) })));
    }
    // The summary as rows (a nested value is a dotted path), strings as written: "stopped", not NaN.
    const rows = flatten(run.summary || {});
    const summary = clear(document.getElementById("run-summary"));
    summary.hidden = !rows.length;
    for (const [k, v] of rows.slice(0, 24)) {
      summary.append(el("div", {}, el("dt", { text: k }), el("dd", { text: typeof v === "number" ? fmtValue(k, v) : fmtPlain(v) })));
    }
    renderConfig();
    renderNotes();
    document.getElementById("run-clone").hidden = !Object.keys(run.config || {}).length;
    const active = ACTIVE.has(run.status) && run.job_id;
    document.getElementById("run-cancel").hidden = !active;
    document.getElementById("run-stop").hidden = !(active && run.status === "running");
  }

  // Tags as chips and the notes as written; an open editor is left alone by the poll that redraws the header.
  function renderNotes() {
    if (document.getElementById("tags-form").hidden) {
      const tags = (run.tags || []).map((t) => el("span", { class: "tag", text: t }));
      clear(document.getElementById("run-tags")).append(...(tags.length ? tags : [el("span", { class: "muted", text: "none" })]));
    }
    if (document.getElementById("notes-form").hidden) {
      const text = document.getElementById("run-notes-text");
      text.textContent = run.notes || "No notes yet.";
      text.classList.toggle("empty-notes", !run.notes);
    }
  }

  function openEditor(which) {
    const formNode = document.getElementById(`${which}-form`);
    const input = document.getElementById(`${which}-input`);
    input.value = which === "tags" ? (run.tags || []).join(", ") : run.notes || "";
    document.getElementById(`${which}-error`).textContent = "";
    formNode.hidden = false;
    document.getElementById(`${which}-edit`).hidden = true;
    if (which === "tags") document.getElementById("run-tags").hidden = true;
    else document.getElementById("run-notes-text").hidden = true;
    input.focus();
  }

  function closeEditor(which) {
    document.getElementById(`${which}-form`).hidden = true;
    document.getElementById(`${which}-edit`).hidden = false;
    document.getElementById(which === "tags" ? "run-tags" : "run-notes-text").hidden = false;
    renderNotes();
  }

  // PATCH /api/runs/{id} with the one field edited; the server's refusal (it names the field) shows beside it.
  async function saveEditor(which) {
    const raw = document.getElementById(`${which}-input`).value;
    const body = which === "tags" ? { tags: raw.split(",").map((t) => t.trim()).filter(Boolean) } : { notes: raw.trim() ? raw : null };
    try {
      run = await write(`/api/runs/${runId}`, body, "PATCH");
      closeEditor(which);
      renderHeader();
    } catch (err) {
      document.getElementById(`${which}-error`).textContent = err.message || String(err);
    }
  }

  for (const which of ["tags", "notes"]) {
    document.getElementById(`${which}-edit`).addEventListener("click", () => openEditor(which));
    document.getElementById(`${which}-cancel`).addEventListener("click", () => closeEditor(which));
    document.getElementById(`${which}-form`).addEventListener("submit", (event) => {
      event.preventDefault();
      saveEditor(which);
    });
    document.getElementById(`${which}-form`).addEventListener("keydown", (event) => {
      if (event.key === "Escape") closeEditor(which);
      if (event.key === "Enter" && (event.ctrlKey || event.metaKey)) {
        event.preventDefault();
        saveEditor(which);
      }
    });
  }

  // The config as rows of path and value, exactly as given; beside another run's when one is picked, with the
  // rows that differ marked (and, on request, alone).
  function renderConfig() {
    const root = clear(document.getElementById("run-config"));
    const mine = new Map(flatten(run.config || {}));
    const theirs = otherConfig ? new Map(flatten(otherConfig.config || {})) : null;
    const paths = [...mine.keys(), ...(theirs ? [...theirs.keys()].filter((p) => !mine.has(p)) : [])];
    if (!paths.length) {
      root.append(el("p", { class: "muted", text: "No config recorded." }));
      return;
    }
    const cell = (map, path) => (map.has(path) ? fmtExact(map.get(path)) : "—");
    const rows = paths.map((path) => {
      const differs = theirs !== null && cell(mine, path) !== cell(theirs, path);
      return el("tr", { class: differs ? "differs" : "" },
        el("td", { class: "path", text: path }),
        el("td", { class: "value", text: cell(mine, path) }),
        theirs ? el("td", { class: "other", text: cell(theirs, path) }) : null);
    });
    const head = ["field", "this run", ...(theirs ? [`run ${otherConfig.id}${otherConfig.name ? ` (${otherConfig.name})` : ""}`] : [])];
    const onlyDiff = document.getElementById("config-only-diff");
    root.append(el("table", { class: `data compact config-table${onlyDiff.checked && theirs ? " only-diff" : ""}`, id: "config-table" },
      el("thead", {}, el("tr", {}, ...head.map((h) => el("th", { text: h })))),
      el("tbody", {}, rows)));
    const count = theirs ? rows.filter((r) => r.classList.contains("differs")).length : null;
    document.getElementById("config-diff-note").textContent = count === null ? "" : `${count} field${count === 1 ? "" : "s"} differ`;
  }

  async function diffWith(value) {
    const id = Number(value);
    if (!value) {
      otherConfig = null;
    } else if (!Number.isInteger(id) || id < 1) {
      flash(`"${value}" is not a run id: give a whole number, e.g. ${runId === 1 ? 2 : 1}`);
      return;
    } else {
      try {
        const other = await request(`/api/runs/${id}`);
        otherConfig = { id, name: other.name, config: other.config || {} };
      } catch (err) {
        flash(`Cannot diff with run ${id}: ${err.message}`);
        return;
      }
    }
    flash("");
    renderConfig();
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
    root.append(el("p", {}, `job ${job.id} `, statusBadge(job.status), ` · attempt ${job.attempt ?? job.attempts + 1} of ${job.max_attempts}`,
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
    keyMeta = new Map(keys.filter((k) => typeof k === "object").map((k) => [keyName(k), k]));
    renderHeadline();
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
  document.getElementById("config-diff-form").addEventListener("submit", (event) => {
    event.preventDefault();
    diffWith(document.getElementById("config-diff-run").value.trim());
  });
  document.getElementById("config-only-diff").addEventListener("change", renderConfig);

  stopPolling = poll(load, 4000);
})();
