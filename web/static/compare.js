// Compare page: draws exactly what GET /api/compare computed — per group the centre line, the 95% band,
// n per grid point — plus per-seed traces on demand, the threshold as a line with each group's time to reach
// it, and the time-to-threshold table. The y range fits the means and the seeds' data; a band reaching beyond
// it (a t interval at n = 2 is wide) is clipped at the plot's edge and marked there. Each group is drawn over
// the x its runs have data for (its extent) and no further. Also from the answer: what was chosen by default
// and why, the runs left out (with a way to include them), the probability of improvement between groups in
// words, and parallel coordinates of the config fields that vary against the final metric.
"use strict";

(() => {
  const { el, clear, request, items, fmtNumber, fmtDuration, fmtSteps, flash, plotlyConfig, plotlyLayout, plotlyText, PALETTE, rgba,
    ApiError } = Canary;
  const { unitOf, isFraction } = MetricNames;
  const form = document.getElementById("compare-form");
  const chart = document.getElementById("compare-chart");
  const FIELDS = ["run_ids", "group", "tag", "status", "include", "metric", "group_by", "x", "center", "band", "points", "threshold", "direction"];
  const GROUP_BY_HINTS = ["group", "algo", "env.id", "env.num_envs", "seed", "sac.batch_size", "sac.policy_lr", "sac.q_lr",
    "sac.num_q", "sac.replay.kind", "ppo.num_steps", "ppo.learning_rate", "env.staggered_reset", "warm_start.replay_from", "warm_start.init_from", "warm_start.bc.demos"];
  let answer = null;
  let clipped = []; // groups whose band runs past the plot's y range: {label, count, points}


  function readUrl() {
    const q = new URLSearchParams(location.search);
    for (const name of FIELDS) if (q.has(name)) form.elements[name].value = q.get(name);
    form.elements.traces.checked = q.get("traces") === "true";
    return q;
  }

  function query() {
    const q = new URLSearchParams();
    for (const name of FIELDS) {
      const value = String(form.elements[name].value || "").trim();
      if (value) q.set(name, value);
    }
    if (form.elements.traces.checked) q.set("traces", "true");
    return q;
  }

  function hasSelection(q) {
    return ["run_ids", "group", "tag", "status"].some((k) => q.has(k));
  }

  function xTitle() {
    return answer ? answer.x_label : "";
  }

  function fmtX(value) {
    if (value === null || value === undefined) return "—";
    if (!answer) return fmtNumber(value);
    if (answer.x_axis === "step") return fmtSteps(Math.round(value));
    return fmtDuration(value);
  }

  // One unit for a row of x values, chosen by the largest, so an interval never reads "−709.5 s – 19.8 min".
  function xScale(values) {
    const largest = Math.max(0, ...values.filter((v) => v !== null && v !== undefined && Number.isFinite(v)).map(Math.abs));
    if (answer.x_axis === "step") {
      const [div, suffix] = largest >= 1e6 ? [1e6, "M"] : largest >= 1e4 ? [1e3, "k"] : [1, ""];
      return { num: (v) => (div === 1 ? Math.round(v).toLocaleString("en-US") : `${Number((v / div).toPrecision(3))}${suffix}`), unit: "" };
    }
    const [div, unit] = largest >= 7200 ? [3600, " h"] : largest >= 120 ? [60, " min"] : [1, " s"];
    return { num: (v) => String(Number((v / div).toPrecision(3))), unit };
  }

  // Contiguous index ranges where the band exists (low and high both present).
  function segments(low, high) {
    const out = [];
    let start = -1;
    for (let i = 0; i <= low.length; i++) {
      const ok = i < low.length && low[i] !== null && high[i] !== null;
      if (ok && start < 0) start = i;
      if (!ok && start >= 0) {
        out.push([start, i]);
        start = -1;
      }
    }
    return out;
  }

  // The y range the means and the seeds' values span (and the threshold), padded by 5%: a band is drawn
  // inside it, clipped at its edge, so that an interval wider than the data cannot squash the means.
  function yRange() {
    let lo = Infinity;
    let hi = -Infinity;
    const take = (v) => {
      if (v === null || !Number.isFinite(v)) return;
      if (v < lo) lo = v;
      if (v > hi) hi = v;
    };
    for (const g of answer.groups) {
      g.center.forEach(take);
      for (const t of g.traces || []) t.y.forEach(take);
    }
    if (answer.threshold) take(answer.threshold.value);
    if (lo > hi) return null;
    const pad = hi > lo ? (hi - lo) * 0.05 : lo === 0 ? 1 : Math.abs(lo) * 0.1;
    return [lo - pad, hi + pad];
  }

  // The band's points clipped into [lo, hi], and the clipped stretches as edge lines (null between them).
  function clipBand(g, range) {
    const [lo, hi] = range;
    const low = g.low.map((v) => (v === null ? null : Math.max(lo, Math.min(hi, v))));
    const high = g.high.map((v) => (v === null ? null : Math.max(lo, Math.min(hi, v))));
    const edge = (values, bound, beyond) => values.map((v) => (v !== null && beyond(v) ? bound : null));
    const top = edge(g.high, hi, (v) => v > hi);
    const bottom = edge(g.low, lo, (v) => v < lo);
    const count = g.x.filter((_, i) => top[i] !== null || bottom[i] !== null).length;
    return { low, high, top, bottom, count };
  }

  const BAND_NAMES = { t95: "95% CI", bootstrap95: "95% bootstrap CI", none: "" };

  function yFormat() {
    return isFraction(answer.metric) ? ":.3~%" : ":.4~g";
  }

  function traces(range) {
    const out = [];
    const showSeeds = form.elements.traces.checked;
    const unit = isFraction(answer.metric) ? "" : unitOf(answer.metric);
    const suffix = unit ? ` ${unit}` : "";
    const bandName = BAND_NAMES[answer.method.band] ?? "95% CI";
    const centre = answer.method.center === "iqm" ? "IQM" : "mean";
    const fmt = yFormat();
    clipped = [];
    answer.groups.map(withinExtent).forEach((g, gi) => {
      const color = PALETTE[gi % PALETTE.length];
      const name = plotlyText(`${g.label} (n=${g.n_runs})`);
      const band = range ? clipBand(g, range) : { low: g.low, high: g.high, top: [], bottom: [], count: 0 };
      for (const [a, b] of segments(band.low, band.high)) {
        const xs = g.x.slice(a, b);
        out.push({
          x: [...xs, ...xs.slice().reverse()],
          y: [...band.high.slice(a, b), ...band.low.slice(a, b).reverse()],
          fill: "toself", fillcolor: rgba(color, 0.18), line: { width: 0 }, mode: "lines",
          hoverinfo: "skip", showlegend: false, legendgroup: `g${gi}`, name: `${name} band`,
          meta: { kind: "band", group: g.label },
        });
      }
      if (band.count) {
        clipped.push({ label: g.label, count: band.count, points: g.x.length });
        // The clipped stretches as a dotted line on the edge they run past: the band goes on beyond the plot.
        out.push({
          x: [...g.x, null, ...g.x], y: [...band.top, null, ...band.bottom], customdata: [...g.high, null, ...g.low],
          mode: "lines", line: { color, width: 3, dash: "dot" }, connectgaps: false, legendgroup: `g${gi}`, showlegend: false,
          name: `${name} band clipped`, hoverinfo: "skip", // the centre's hover gives the whole interval
          meta: { kind: "clipped", group: g.label },
        });
      }
      if (showSeeds) {
        (g.traces || []).forEach((t) => {
          out.push({
            x: g.x, y: t.y, mode: "lines", line: { color: rgba(color, 0.45), width: 1 }, legendgroup: `g${gi}`,
            showlegend: false, name: plotlyText(t.name || `run ${t.run_id}`), meta: { kind: "trace", group: g.label, run_id: t.run_id },
            hovertemplate: `%{y${fmt}}${suffix}`,
          });
        });
      }
      const interval = bandName ? ` (${bandName} %{customdata[0]${fmt}} to %{customdata[1]${fmt}})` : "";
      out.push({
        x: g.x, y: g.center, mode: "lines", line: { color, width: 2.2 }, name, legendgroup: `g${gi}`,
        customdata: g.x.map((_, i) => [g.low[i], g.high[i], g.n[i]]),
        hovertemplate: `${centre} %{y${fmt}}${suffix}${interval} · n = %{customdata[2]}`, meta: { kind: "center", group: g.label },
      });
      out.push({
        x: g.x, y: g.n, mode: "lines", line: { color, width: 1.2, shape: "hv" }, yaxis: "y2", legendgroup: `g${gi}`,
        showlegend: false, name: `${name} n`, hovertemplate: "n=%{y}", meta: { kind: "n", group: g.label },
      });
      out.push(...reachTrace(g, color, gi, name));
    });
    return out;
  }

  // The group's grid points inside the x its runs have data for: a curve is never drawn past where they stop.
  function withinExtent(g) {
    const ext = g.extent;
    if (!ext || !g.x.length) return g;
    const keep = g.x.map((x) => x >= ext.x_first && x <= ext.x_last);
    if (keep.every(Boolean)) return g;
    const pick = (values) => values.filter((_, i) => keep[i]);
    return { ...g, x: pick(g.x), center: pick(g.center), low: pick(g.low), high: pick(g.high), n: pick(g.n),
      traces: (g.traces || []).map((t) => ({ ...t, y: pick(t.y) })) };
  }

  // Where a group's mean first reaches the threshold, on the threshold line, with its interval as an error bar
  // (drawn from 0 at the least: a time or a step count is never negative).
  function reachTrace(g, color, gi, name) {
    const r = g.time_to_threshold;
    if (!answer.threshold || !r || r.mean === null || r.mean === undefined) return [];
    const hasCi = r.low !== null && r.high !== null;
    const low = hasCi ? Math.max(0, r.low) : r.mean; // the server cuts it at 0 already
    const label = hasCi ? `${fmtX(r.mean)} (95% CI ${fmtX(low)} – ${fmtX(r.high)})` : fmtX(r.mean);
    return [{
      x: [r.mean], y: [answer.threshold.value], mode: "markers", legendgroup: `g${gi}`, showlegend: false,
      marker: { color, size: 9, symbol: "diamond", line: { color: "#fff", width: 1 } },
      error_x: hasCi ? { type: "data", symmetric: false, array: [r.high - r.mean], arrayminus: [r.mean - low], color, thickness: 1.5, width: 4 } : undefined,
      name: `${name} reaches`, text: [plotlyText(`${g.label} reaches it at ${label}; ${r.reached} of ${r.n_runs} runs`)],
      hovertemplate: "%{text}<extra></extra>", meta: { kind: "reach", group: g.label },
    }];
  }

  function drawChart() {
    const maxN = Math.max(1, ...answer.groups.map((g) => g.n_runs));
    const range = yRange();
    const shapes = [];
    const annotations = [];
    if (answer.threshold) {
      const t = answer.threshold;
      shapes.push({ type: "line", name: "threshold", xref: "paper", x0: 0, x1: 1, yref: "y", y0: t.value, y1: t.value,
        line: { color: "#111827", width: 1.2, dash: "dash" } });
      annotations.push({ xref: "paper", x: 1, yref: "y", y: t.value, xanchor: "right", yanchor: "bottom", showarrow: false,
        text: `threshold ${t.direction === "above" ? "≥" : "≤"} ${fmtNumber(t.value)}`, font: { size: 11, color: "#111827" },
        bgcolor: "rgba(255,255,255,0.8)" });
    }
    const seconds = answer.x_axis !== "step";
    // x spans the groups' extents: an interval of the time to threshold may reach past them (it is cut there).
    const spans = answer.groups.filter((g) => g.extent);
    const xs = spans.flatMap((g) => [g.extent.x_first, g.extent.x_last]);
    const xRange = xs.length && Math.max(...xs) > Math.min(...xs) ? { range: [Math.min(...xs), Math.max(...xs)], autorange: false } : {};
    // Where a group's data end before the others', a dotted line in its colour says so.
    const lastX = Math.max(...xs);
    answer.groups.forEach((g, gi) => {
      if (!g.extent || !(g.extent.x_last < lastX)) return;
      const color = PALETTE[gi % PALETTE.length];
      shapes.push({ type: "line", name: "data-end", xref: "x", x0: g.extent.x_last, x1: g.extent.x_last, yref: "y domain", y0: 0, y1: 1,
        line: { color, width: 1, dash: "dot" } });
      annotations.push({ xref: "x", x: g.extent.x_last, yref: "y domain", y: 0, xanchor: "right", yanchor: "bottom", showarrow: false,
        textangle: -90, text: plotlyText(`${g.label}: data end`), font: { size: 10, color } });
    });
    const layout = plotlyLayout({
      height: 520,
      xaxis: { title: { text: plotlyText(xTitle()) }, gridcolor: "#eee", zeroline: false, anchor: "y2",
        ticksuffix: seconds ? " s" : "", hoverformat: seconds ? ".1f" : ",d", ...xRange },
      yaxis: { title: { text: plotlyText(answer.metric) }, domain: [0.27, 1], gridcolor: "#eee", zeroline: false,
        ...(range ? { range, autorange: false } : {}) },
      yaxis2: { title: { text: "n" }, domain: [0, 0.2], range: [0, maxN + 0.5], dtick: Math.max(1, Math.ceil(maxN / 4)), gridcolor: "#eee" },
      legend: { orientation: "h", y: 1.08, x: 0 },
      margin: { l: 64, r: 16, t: 36, b: 48 },
      shapes, annotations,
    });
    Plotly.react(chart, traces(range), layout, plotlyConfig);
  }

  function warnings() {
    const root = clear(document.getElementById("compare-warnings"));
    for (const g of answer.groups) {
      if (g.warning) root.append(el("div", { class: "warning small-n" }, el("strong", { text: g.label }), `: ${g.warning}`));
      for (const ex of g.excluded || []) {
        root.append(el("div", { class: "warning excluded" }, el("strong", { text: g.label }), `: left out — ${ex.reason}`));
      }
    }
    for (const c of clipped) {
      root.append(el("div", { class: "warning clipped" }, el("strong", { text: c.label }),
        `: the band goes beyond the means and data at ${c.count} of ${c.points} points and is clipped at the plot's edge (dotted there); the y range fits the means and the seeds' values.`));
    }
  }

  function nRange(g) {
    const present = g.n.filter((n) => n > 0);
    if (!present.length) return "0";
    const lo = Math.min(...present);
    const hi = Math.max(...present);
    return lo === hi ? String(lo) : `${lo}–${hi}`;
  }

  function groupsTable() {
    const root = clear(document.getElementById("compare-groups"));
    const rows = answer.groups.map((g, gi) => el("tr", { class: g.warning ? "has-warning" : "" },
      el("td", {}, el("span", { class: "swatch", style: `background:${PALETTE[gi % PALETTE.length]}` }), el("span", { class: "group-label", text: g.label })),
      el("td", { class: "num n-runs", text: String(g.n_runs) }),
      el("td", { class: "num", text: nRange(g) }),
      el("td", { class: "seed-links" }, ...g.runs.map((r, i) => [i ? ", " : "", el("a", { href: `/runs/${r.id}`, text: r.name || `run ${r.id}`, title: `run ${r.id}, seed ${r.seed ?? "?"}, ends at ${fmtX(r.x_last)}` })])),
      el("td", {}, g.warning ? el("span", { class: "badge warn", text: g.n_runs < 2 ? "no band" : "n < 5", title: g.warning }) : ""),
    ));
    root.append(el("div", { class: "table-wrap" }, el("table", { class: "data", id: "groups-table" },
      el("thead", {}, el("tr", {}, ...["group", "runs", "n per x", "seeds", ""].map((h) => el("th", { text: h })))),
      el("tbody", {}, rows))));
  }

  function thresholdTable() {
    const root = clear(document.getElementById("compare-threshold"));
    if (!answer.threshold) {
      root.append(el("p", { class: "muted", text: "Give a threshold (e.g. 0.9 for eval/success_once) to see how long each group takes to reach it." }));
      return;
    }
    const t = answer.threshold;
    root.append(el("p", { class: "muted", text: `first ${answer.x_label} at which ${answer.metric} ${t.direction === "above" ? "≥" : "≤"} ${t.value}; mean over the seeds that got there, Student-t 95% interval cut at 0; seeds that never get there are censored at the end of their data (not in the mean)` }));
    const what = answer.x_axis === "step" ? "a step count" : "a time";
    const rows = answer.groups.map((g) => {
      const r = g.time_to_threshold;
      const perRun = r.per_run || [];
      const censored = new Map((r.censored || []).map((c) => [c.run_id, c.at]));
      const { num, unit } = xScale([r.mean, r.low, r.high, ...perRun.map((p) => p.x), ...censored.values()]);
      const names = new Map((g.runs || []).map((run) => [run.id, run.name || `run ${run.id}`]));
      let ci = "—";
      if (r.low !== null && r.high !== null) {
        // The t interval can reach below 0 at small n; the time itself cannot, so the server cuts it at 0.
        const below = r.low_clipped ? r.low_unbounded : r.low < 0 ? r.low : null;
        const low = below !== null && below !== undefined
          ? el("span", { class: "clipped-bound", text: "0", title: `the t interval's lower end is ${num(below)}${unit}; ${what} is never negative, so it is cut at 0` })
          : num(r.low);
        ci = [low, ` – ${num(r.high)}${unit}`];
      }
      return el("tr", {},
        el("td", { text: g.label }),
        el("td", { class: "num reached", text: `${r.reached} of ${r.n_runs}` }),
        el("td", { class: "num mean", text: r.mean === null ? "—" : `${num(r.mean)}${unit}` }),
        el("td", { class: "num ci" }, ci),
        // One line per seed: long run names then wrap within their own line, not across the panel.
        el("td", { class: "per-seed" }, ...perRun.map((p) => el("div", { text: `${names.get(p.run_id) || `run ${p.run_id}`}: ${p.x !== null ? `${num(p.x)}${unit}`
          : censored.get(p.run_id) !== undefined && censored.get(p.run_id) !== null ? `not reached by ${num(censored.get(p.run_id))}${unit} (censored)` : "not reached"}` }))),
        el("td", { class: "notes", text: (r.notes || []).join("; ") }),
      );
    });
    // In a scrolling wrapper: a table wider than its panel (many long names) scrolls inside it.
    root.append(el("div", { class: "table-wrap" }, el("table", { class: "data", id: "threshold-table" },
      el("thead", {}, el("tr", {}, ...["group", "reached", "mean", "95% CI", "per seed", "notes"].map((h) => el("th", { text: h })))),
      el("tbody", {}, rows))));
  }

  // What the answer chose because the query left it open, and why: the metric and the grouping.
  function choices() {
    const root = clear(document.getElementById("compare-choices"));
    const m = answer.metric_choice;
    if (m && m.default) {
      root.append(el("div", { class: "choice metric-choice" }, "metric ", el("strong", { text: answer.metric }),
        ` — chosen by default: ${m.reason}`));
    }
    const g = answer.grouping;
    if (g && g.default) {
      root.append(el("div", { class: "choice grouping-choice" }, "grouped by ", el("strong", { text: g.group_by.join(", ") }),
        ` — chosen by default: ${g.reason}`));
    }
    form.elements.metric.placeholder = m && m.default ? `default: ${answer.metric}` : "default: a return all runs log";
    form.elements.group_by.placeholder = g && g.default ? `default: ${g.group_by.join(",")}` : "default: the config fields that differ";
  }

  function includedStatuses() {
    return new Set(String(form.elements.include.value || "").split(",").map((s) => s.trim()).filter(Boolean));
  }

  function toggleInclude(status, on) {
    const set = includedStatuses();
    if (on) set.add(status);
    else set.delete(status);
    form.elements.include.value = [...set].join(",");
    run(true);
  }

  // The runs left out (not succeeded), each with its reason, and a box per status that brings them in.
  function excludedList() {
    const root = clear(document.getElementById("compare-excluded"));
    const sel = answer.selection;
    if (!sel) return;
    if (sel.fallback) root.append(el("div", { class: "warning fallback" }, el("strong", { text: "No finished runs" }), `: ${sel.fallback}`));
    const included = includedStatuses();
    const counts = new Map(Object.entries(sel.excluded_by_status || {}));
    for (const u of sel.unfinished_compared || []) if (!sel.fallback) counts.set(u.status, (counts.get(u.status) || 0) + 1);
    for (const status of included) if (status !== "all" && !counts.has(status)) counts.set(status, 0);
    if (!sel.excluded.length && !counts.size && !included.has("all")) return;
    const box = el("div", { class: "warning excluded", id: "excluded-runs" });
    if (sel.excluded.length) {
      box.append(el("strong", { text: `Left out: ${sel.excluded.length} of ${sel.selected} runs` }),
        ` — ${sel.rule}.`,
        el("ul", {}, ...sel.excluded.map((e) => el("li", { class: "excluded-run", dataset: { status: e.status } },
          el("a", { href: `/runs/${e.run_id}`, text: e.name || `run ${e.run_id}` }), e.group ? ` (${e.group})` : "", `: ${e.reason}`))));
    } else if ((sel.unfinished_compared || []).length) {
      box.append(el("strong", { text: `Compared although not succeeded: ${sel.unfinished_compared.length} runs` }), ` — ${sel.rule}.`);
    }
    const boxes = [...counts.entries()].map(([status, n]) => el("label", { class: "include-status" },
      el("input", { type: "checkbox", value: status, checked: included.has(status) || included.has("all"),
        onchange: (ev) => toggleInclude(status, ev.target.checked) }),
      ` include ${status}${n ? ` (${n})` : ""}`));
    if (boxes.length) box.append(el("div", { class: "include-boxes" }, ...boxes));
    root.append(box);
  }

  // P(A > B) between groups, in words, as the server wrote it.
  function improvementList() {
    const root = clear(document.getElementById("compare-improvement"));
    const imp = answer.improvement;
    if (!imp) {
      root.append(el("p", { class: "muted", text: "With two groups or more: how likely a run of one beats a run of the other." }));
      return;
    }
    const items = [];
    for (const p of imp.pairs) {
      items.push(el("li", { class: "improvement final", text: p.final.text }));
      if (p.time_to_threshold) items.push(el("li", { class: "improvement threshold", text: p.time_to_threshold.text || p.time_to_threshold.note }));
    }
    root.append(el("ul", { id: "improvement-list" }, ...items),
      el("p", { class: "muted", text: `${imp.method}. Final: ${imp.final}.${answer.threshold ? ` Time to threshold: ${imp.time_to_threshold}.` : ""} Pairs: ${imp.pairs_of}.` }));
  }

  // Parallel coordinates: one line per run across the config fields that vary, ending on its final metric.
  // Drawn as ordinary (SVG) plotly lines on axes scaled to [0, 1]: plotly's parcoords trace compiles its WebGL
  // shaders with eval, which the dashboard's Content-Security-Policy forbids, so it would only say "WebGL is
  // not supported". Numeric axes spanning more than two decades of positive values (learning rates) are log.
  function parallelAxes(par) {
    const axes = par.fields.map((f) => ({ ...f, label: f.same_split && f.same_split.length ? `${f.path} (+${f.same_split.length})` : f.path }));
    axes.push({ path: par.metric.label, label: par.metric.label, kind: "numeric", values: par.metric.values, metric: true });
    return axes.map((a) => {
      if (a.kind === "category") {
        const last = Math.max(1, a.categories.length - 1);
        const pos = (i) => (a.categories.length === 1 ? 0.5 : i / last);
        return { ...a, y: a.values.map(pos), shown: a.values.map((i) => a.categories[i]),
          ticks: a.categories.map((c, i) => [pos(i), c]) };
      }
      const lo = Math.min(...a.values);
      const hi = Math.max(...a.values);
      const log = lo > 0 && hi / lo > 100;
      const t = (v) => (log ? Math.log10(v) : v);
      const span = t(hi) - t(lo);
      const pos = (v) => (span > 0 ? (t(v) - t(lo)) / span : 0.5);
      const at = (q) => (log ? 10 ** (t(lo) + q * span) : lo + q * span);
      const ticks = span > 0 ? [0, 0.25, 0.5, 0.75, 1].map((q) => [q, fmtNumber(at(q))]) : [[0.5, fmtNumber(lo)]];
      return { ...a, label: log ? `${a.label} (log)` : a.label, y: a.values.map(pos), shown: a.values.map((v) => fmtNumber(v)), ticks };
    });
  }

  function parallelChart() {
    const div = document.getElementById("compare-parallel");
    const note = document.getElementById("compare-parallel-note");
    const par = answer.parallel;
    if (!par || !par.fields.length) {
      Plotly.purge(div);
      div.hidden = true;
      note.textContent = par ? (par.note || "") : "";
      return;
    }
    div.hidden = false;
    note.textContent = par.note || `${par.runs.length} runs, one line each, coloured by group; the last axis is ${par.metric.label} (${par.metric.higher_is_better ? "higher" : "lower"} is better)`;
    const axes = parallelAxes(par);
    const xs = axes.map((_, i) => i);
    const colors = new Map(answer.groups.map((g, gi) => [g.label, PALETTE[gi % PALETTE.length]]));
    const seen = new Set();
    const traces = par.runs.map((r, ri) => {
      const first = !seen.has(r.group);
      seen.add(r.group);
      return {
        x: xs, y: axes.map((a) => a.y[ri]), mode: "lines+markers", line: { color: colors.get(r.group) || "#555", width: 1.6 },
        marker: { size: 5 }, name: plotlyText(r.group), legendgroup: plotlyText(r.group), showlegend: first,
        text: axes.map((a) => plotlyText(`${a.path}: ${a.shown[ri]}`)),
        hovertemplate: `%{text}<extra>${plotlyText(r.name || `run ${r.run_id}`)}</extra>`,
        meta: { kind: "parallel-run", run_id: r.run_id },
      };
    });
    const shapes = xs.map((x) => ({ type: "line", xref: "x", x0: x, x1: x, yref: "y", y0: 0, y1: 1, line: { color: "#9ca3af", width: 1 } }));
    const annotations = axes.flatMap((a, i) => a.ticks.map(([y, text]) => ({ xref: "x", x: i, yref: "y", y, text: plotlyText(text),
      showarrow: false, xanchor: "right", xshift: -4, font: { size: 10, color: "#374151" }, bgcolor: "rgba(255,255,255,0.7)" })));
    const layout = plotlyLayout({
      height: 380, hovermode: "closest", shapes, annotations, legend: { orientation: "h", y: 1.12, x: 0 },
      xaxis: { tickvals: xs, ticktext: axes.map((a) => plotlyText(a.label)), range: [-0.6, axes.length - 0.6], showgrid: false, zeroline: false, side: "top" },
      yaxis: { range: [-0.06, 1.06], showticklabels: false, showgrid: false, zeroline: false, fixedrange: true },
      margin: { l: 24, r: 24, t: 64, b: 16 },
    });
    Plotly.react(div, traces, layout, plotlyConfig);
  }

  function suggest(runs) {
    const paths = new Set(GROUP_BY_HINTS);
    const walk = (node, prefix) => {
      if (!node || typeof node !== "object" || Array.isArray(node)) return;
      for (const [k, v] of Object.entries(node)) {
        paths.add(prefix + k);
        walk(v, `${prefix}${k}.`);
      }
    };
    for (const run of runs) walk(run.config || {}, "");
    clear(document.getElementById("group-by-list")).append(...[...paths].sort().map((p) => el("option", { value: p })));
  }

  async function loadSuggestions(q) {
    const ids = (q.get("run_ids") || "").split(",").map((s) => s.trim()).filter(Boolean).slice(0, 12);
    const listQuery = new URLSearchParams({ limit: "50" });
    for (const k of ["group", "tag", "status"]) if (q.get(k)) listQuery.set(k, q.get(k));
    let runs = [];
    if (ids.length) runs = await Promise.all(ids.map((id) => request(`/api/runs/${id}`).catch(() => null)));
    else if (hasSelection(q)) runs = items(await request(`/api/runs?${listQuery}`).catch(() => []), "runs");
    runs = runs.filter(Boolean);
    suggest(runs);
    const keySets = await Promise.all(runs.slice(0, 12).map((r) => request(`/api/runs/${r.id}/metrics/keys`).catch(() => [])));
    const keys = new Set();
    for (const set of keySets) for (const k of items(set, "keys")) keys.add(typeof k === "string" ? k : k.key || k.name);
    clear(document.getElementById("metric-list")).append(...[...keys].sort().map((k) => el("option", { value: k })));
  }

  async function run(push) {
    const q = query();
    if (push) history.replaceState(null, "", `?${q}`);
    document.getElementById("compare-json").setAttribute("href", `/api/compare?${q}`);
    const csv = new URLSearchParams(q);
    csv.set("format", "csv");
    document.getElementById("compare-csv").setAttribute("href", `/api/compare?${csv}`);
    if (!hasSelection(q)) {
      document.getElementById("compare-empty").hidden = false;
      return;
    }
    loadSuggestions(q).catch(() => {});
    // The seeds' curves come along always: the y range fits them; they are drawn only when asked for.
    const asked = new URLSearchParams(q);
    asked.set("traces", "true");
    try {
      answer = await request(`/api/compare?${asked}`);
    } catch (err) {
      // Runs logged by the SDK often have no rollout/update timing: fall back to env steps and say so.
      if (err instanceof ApiError && q.get("x") === "train_time" && /time\/rollout_time/.test(err.message)) {
        form.elements.x.value = "step";
        flash("These runs log no time/rollout_time and time/update_time, so there is no training-time axis: showing env steps.", "info");
        return run(true);
      }
      answer = null;
      Plotly.purge(chart);
      Plotly.purge(document.getElementById("compare-parallel"));
      for (const id of ["compare-groups", "compare-warnings", "compare-choices", "compare-excluded"]) clear(document.getElementById(id));
      flash(err.message);
      return;
    }
    if (!(q.get("x") === "step" && document.getElementById("flash").classList.contains("info"))) flash("");
    document.getElementById("compare-empty").hidden = true;
    document.getElementById("compare-method").textContent = `${answer.method.description} · x: ${answer.x_label}`;
    drawChart();
    warnings(); // after drawChart, which finds the clipped bands
    choices();
    excludedList();
    groupsTable();
    thresholdTable();
    improvementList();
    parallelChart();
  }

  form.addEventListener("submit", (event) => {
    event.preventDefault();
    run(true);
  });
  // The seeds' curves are in every answer: showing or hiding them is a redraw, not a new request.
  form.elements.traces.addEventListener("change", () => {
    if (answer) drawChart();
  });
  form.elements.center.addEventListener("change", () => {
    // The t interval belongs to the mean: switching to IQM picks its bootstrap band.
    if (form.elements.center.value === "iqm" && form.elements.band.value === "t95") form.elements.band.value = "bootstrap95";
  });

  const initial = readUrl();
  if (!initial.has("x")) form.elements.x.value = "train_time";
  run(false);
})();
