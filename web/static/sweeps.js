// Sweeps pages: the list of sweeps (/sweeps), and one sweep (/sweeps/{id}) with its points and their seeds,
// the swept fields against the metric (parallel coordinates), each field's effect, parameter importance, the
// best point, and cancel. The page draws what GET /api/sweeps/{id} computed (means, intervals, importance);
// every string from the API reaches the page as text, and goes through plotlyText before plotly sees it.
"use strict";

(() => {
  const { el, clear, request, write, poll, flash, items, statusBadge, fmtNumber, fmtSteps, fmtAgo, fmtTime,
    plotlyConfig, plotlyLayout, plotlyText, ApiError } = Canary;
  const LIVE_TRIALS = new Set(["queued", "running", "stopping"]);
  const ENDED_POINTS = ["done", "pruned", "failed", "cancelled"];
  const POINT_STATES = ["running", "pruning", ...ENDED_POINTS];
  const TRIAL_OUTCOMES = ["queued", "running", "stopping", "paused", "succeeded", "stopped", "pruned", "failed", "cancelled"];
  // Worst to best: the best point's line is the darkest, so it stands out from the many.
  const SCALE = [[0, [198, 219, 239]], [0.5, [66, 146, 198]], [1, [8, 48, 107]]];
  const PRUNED_COLOR = "#b8bec8";

  function sweepName(sweep) {
    return sweep.name || `sweep ${sweep.id}`;
  }

  // Lower is better for a time to threshold whatever the goal says (the server ranks points the same way).
  function higherIsBetter(metric) {
    return metric.goal === "maximize" && metric.score !== "time_to_threshold";
  }

  function metricLabel(metric) {
    if (metric.score === "time_to_threshold") {
      const unit = metric.axis === "env_steps" ? "env steps" : "s of training";
      const sign = metric.goal === "maximize" ? "≥" : "≤";
      return `${unit} to ${metric.name} ${sign} ${fmtNumber(metric.threshold)}`;
    }
    return `${metric.name} (${metric.score})`;
  }

  function fmtValue(value) {
    if (value === null || value === undefined) return "";
    if (typeof value === "number") return fmtNumber(value);
    if (typeof value === "string") return value;
    return JSON.stringify(value);
  }

  function valueKey(value) {
    return JSON.stringify(value);
  }

  function intervalText(m) {
    if (!m || m.center === null || m.center === undefined) return "";
    return m.low === null || m.low === undefined ? "" : `[${fmtNumber(m.low)}, ${fmtNumber(m.high)}]`;
  }

  // "-640 [-700, -580] n=3", with what is partial or unreached said in words.
  function metricCell(m) {
    const cell = el("td", { class: "num metric-cell", title: (m.notes || []).join("; ") || null });
    if (m.center === null || m.center === undefined) {
      cell.append(el("span", { class: "muted", text: (m.notes || [])[0] || "nothing logged yet" }));
      return cell;
    }
    cell.append(el("span", { class: "metric-center", text: fmtNumber(m.center) }));
    const interval = intervalText(m);
    if (interval) cell.append(" ", el("span", { class: "interval", text: interval }));
    const extra = [`n=${m.n}`];
    if (m.reached !== null && m.reached !== undefined) extra.push(`reached by ${m.reached}`);
    if (m.partial) extra.push("so far");
    cell.append(" ", el("span", { class: "interval", text: extra.join(", ") }));
    return cell;
  }

  function countsLine(counts, order) {
    return order.filter((k) => counts[k]).map((k) => `${counts[k]} ${k}`).join(" · ");
  }

  // --- the list ---------------------------------------------------------------------------------------

  function listPage() {
    let last = "";

    function row(sweep) {
      const points = sweep.counts.points;
      const ended = ENDED_POINTS.reduce((sum, s) => sum + (points[s] || 0), 0);
      const best = sweep.best_score === null ? "" : fmtNumber(sweep.best_score);
      return el("tr", { dataset: { sweepId: sweep.id } },
        el("td", { class: "num", text: String(sweep.id) }),
        el("td", { class: "name" }, el("a", { class: "sweep-name", href: `/sweeps/${sweep.id}`, text: sweepName(sweep) })),
        el("td", {}, statusBadge(sweep.state), sweep.reason ? el("span", { class: "muted", text: ` ${sweep.reason}` }) : ""),
        el("td", { text: sweep.method }),
        el("td", { text: `${metricLabel(sweep.metric)}, ${higherIsBetter(sweep.metric) ? "higher" : "lower"} is better` }),
        el("td", { text: sweep.parameters.join(", ") }),
        el("td", { class: "num", text: String(sweep.seeds.length), title: `seeds ${sweep.seeds.join(", ")}` }),
        el("td", { class: "points-cell" }, `${ended} of ${sweep.planned_points} ended`,
          el("div", { class: "muted", text: countsLine(points, POINT_STATES) })),
        el("td", { class: "muted", text: countsLine(sweep.counts.trials, TRIAL_OUTCOMES) }),
        el("td", { class: "num best-score", text: best }),
        el("td", { text: fmtAgo(sweep.created_at), title: sweep.created_at }),
      );
    }

    async function load() {
      const answer = await request("/api/sweeps?limit=1000");
      const text = JSON.stringify(answer);
      if (text === last) return;
      last = text;
      const sweeps = items(answer, "sweeps");
      clear(document.querySelector("#sweeps-table tbody")).append(...sweeps.map(row));
      document.getElementById("sweeps-empty").hidden = sweeps.length > 0;
      document.getElementById("sweeps-count").textContent = `${answer.total} sweep${answer.total === 1 ? "" : "s"}`;
    }

    poll(load, 3000);
  }

  // --- one sweep --------------------------------------------------------------------------------------

  // How a swept field is laid out on an axis: its grid values or categorical choices evenly spaced in the
  // spec's order (every value gets a tick, drawn or not), a distribution's range linear or log.
  function fieldAxis(path, param, values) {
    const categories = param.values || param.choices;
    if (categories) {
      const keys = categories.map(valueKey);
      const labels = categories.map(fmtValue);
      for (const v of values) {
        if (!keys.includes(valueKey(v))) {
          keys.push(valueKey(v));
          labels.push(fmtValue(v));
        }
      }
      return { path, kind: "category", keys, labels, index: (v) => keys.indexOf(valueKey(v)) };
    }
    const log = param.distribution === "log_uniform" || Boolean(param.log);
    const nums = values.filter((v) => typeof v === "number");
    const lo = Math.min(param.low ?? Infinity, ...nums);
    const hi = Math.max(param.high ?? -Infinity, ...nums);
    return { path, kind: "numeric", log: log && lo > 0, lo, hi };
  }

  // A value's place on a [0, 1] axis, and the axis' tick labels there.
  function scaled(axis) {
    if (axis.kind === "category") {
      const last = Math.max(1, axis.keys.length - 1);
      const pos = (v) => (axis.keys.length === 1 ? 0.5 : axis.index(v) / last);
      return { pos, ticks: axis.labels.map((label, i) => [axis.keys.length === 1 ? 0.5 : i / last, label]) };
    }
    const t = (v) => (axis.log ? Math.log10(v) : v);
    const span = t(axis.hi) - t(axis.lo);
    const pos = (v) => (span > 0 ? (t(v) - t(axis.lo)) / span : 0.5);
    const at = (q) => (axis.log ? 10 ** (t(axis.lo) + q * span) : axis.lo + q * span);
    const ticks = span > 0 ? [0, 0.25, 0.5, 0.75, 1].map((q) => [q, fmtNumber(at(q))]) : [[0.5, fmtNumber(axis.lo)]];
    return { pos, ticks };
  }

  function scaleColor(q) {
    for (let i = 1; i < SCALE.length; i += 1) {
      const [q1, c1] = SCALE[i];
      const [q0, c0] = SCALE[i - 1];
      if (q <= q1 || i === SCALE.length - 1) {
        const f = q1 > q0 ? Math.min(1, Math.max(0, (q - q0) / (q1 - q0))) : 0;
        const c = c0.map((x, j) => Math.round(x + f * (c1[j] - x)));
        return `rgb(${c[0]},${c[1]},${c[2]})`;
      }
    }
    return "#555";
  }

  function pointTitle(point) {
    return `point ${point.number}`;
  }

  function sweepPage() {
    const sweepId = document.body.dataset.sweepId;
    const cancelButton = document.getElementById("sweep-cancel");
    let last = "";
    let shown = null;
    let stop = null;

    function renderHead(sweep) {
      document.getElementById("sweep-name").textContent = sweepName(sweep);
      document.title = `${sweepName(sweep)} · Canary`;
      clear(document.getElementById("sweep-state")).append(statusBadge(sweep.state));
      document.getElementById("sweep-reason").textContent = sweep.reason || "";
      cancelButton.hidden = sweep.state !== "running";
      const compare = document.getElementById("sweep-compare");
      compare.setAttribute("href", Canary.safeHref(sweep.compare_url));
      compare.hidden = false;
      const spec = sweep.spec;
      const early = spec.early_stop || {};
      const pruner = early.pruner && early.pruner !== "none"
        ? `${early.pruner.replace("_", " ")} on ${early.resource === "train_time" ? "training time" : "env steps"} from ${fmtNumber(early.min_resource)}${early.resource === "train_time" ? " s" : ""}, ×${early.reduction_factor} per rung`
        : "no pruner";
      const facts = [
        ["method", sweep.method],
        ["metric", `${metricLabel(sweep.metric)}, ${higherIsBetter(sweep.metric) ? "higher" : "lower"} is better`],
        ["fields", sweep.parameters.join(", ")],
        ["seeds", sweep.seeds.join(", ")],
        ["points", `${sweep.planned_points} planned, ${sweep.max_parallel} at a time`],
        ["early stop", `${pruner}; on collapse: ${early.collapse || "off"}`],
        ["base", sweep.base_source || "inline"],
        ["tag", sweep.tag],
        ["created", fmtTime(sweep.created_at)],
        ["finished", fmtTime(sweep.finished_at)],
      ];
      clear(document.getElementById("sweep-facts")).append(
        ...facts.filter(([, v]) => v).map(([k, v]) => el("div", { dataset: { fact: k } }, el("dt", { text: k }), el("dd", { text: v }))));
      const counts = clear(document.getElementById("sweep-counts"));
      counts.append(el("strong", { text: "points" }));
      for (const s of POINT_STATES) if (sweep.counts.points[s]) counts.append(el("span", { class: "count", dataset: { points: s } }, statusBadge(s), ` ${sweep.counts.points[s]}`));
      counts.append(el("strong", { text: "trials" }));
      for (const s of TRIAL_OUTCOMES) if (sweep.counts.trials[s]) counts.append(el("span", { class: "count", dataset: { trials: s } }, statusBadge(s), ` ${sweep.counts.trials[s]}`));
    }

    function seedLines(point) {
      return point.trials.map((t) => {
        const progress = t.total_timesteps ? `${fmtSteps(t.last_step || 0)}/${fmtSteps(t.total_timesteps)}` : "";
        const line = el("div", { class: "seed-line", dataset: { runId: t.run_id, seed: t.seed } },
          el("a", { href: `/runs/${t.run_id}`, text: `seed ${t.seed}`, title: `run ${t.run_id}, job ${t.job_id}` }),
          statusBadge(t.paused ? "paused" : t.pruned && !LIVE_TRIALS.has(t.status) ? "pruned" : t.status),
          el("span", { class: "muted", text: progress }),
          t.score === null ? "" : el("span", { class: "seed-score", text: fmtNumber(t.score), title: "this seed's score" }));
        // A seed's reason is worth its own line only where it says more than its point's.
        if (t.reason && t.reason !== point.reason) line.append(el("span", { class: "seed-reason", text: t.reason }));
        return line;
      });
    }

    function renderPoints(sweep) {
      const table = document.getElementById("points-table");
      clear(table.tHead).append(el("tr", {},
        el("th", { class: "num", text: "#" }), el("th", { text: "state" }),
        ...sweep.parameters.map((p) => el("th", { class: "param", text: p })),
        el("th", { class: "num", text: metricLabel(sweep.metric) }), el("th", { text: "seeds" }),
        el("th", { text: "reason stopped" }), el("th", { text: "" })));
      const bestId = sweep.best ? sweep.best.point_id : null;
      clear(table.tBodies[0]).append(...sweep.points.map((point) => el("tr", {
        class: point.id === bestId ? "best" : null, dataset: { pointId: point.id, number: point.number, state: point.state } },
      el("td", { class: "num", text: String(point.number) }),
      el("td", {}, statusBadge(point.state)),
      ...sweep.parameters.map((p) => el("td", { class: "param", dataset: { path: p }, text: fmtValue(point.params[p]) })),
      metricCell(point.metric),
      el("td", { class: "seeds" }, seedLines(point)),
      el("td", { class: "reason", text: point.reason || "" }),
      el("td", {}, el("a", { class: "point-compare", href: point.compare_url, text: "Compare" })))));
      document.getElementById("points-empty").hidden = sweep.points.length > 0;
    }

    function renderBest(sweep) {
      const root = clear(document.getElementById("sweep-best"));
      const best = sweep.best;
      if (!best) {
        root.append(el("p", { class: "muted", text: "No point has ended with a score yet." }));
        return;
      }
      const point = sweep.points.find((p) => p.id === best.point_id);
      const seeds = point ? point.trials : best.run_ids.map((id) => ({ run_id: id, seed: null }));
      const interval = intervalText(best.metric);
      root.append(el("div", { class: "best-box", id: "best-point", dataset: { number: best.number } },
        el("div", {}, el("span", { class: "best-score", text: fmtNumber(best.metric.center ?? best.score) }),
          " ", el("span", { class: "interval", text: `${interval} ${metricLabel(sweep.metric)}, mean of ${best.metric.n} seed${best.metric.n === 1 ? "" : "s"}`.trim() })),
        el("dl", { class: "facts" }, Object.entries(best.params).map(([k, v]) => el("div", {}, el("dt", { text: k }), el("dd", { text: fmtValue(v) })))),
        el("p", {}, `${pointTitle(best)}; its seeds: `,
          ...seeds.flatMap((t, i) => [i ? ", " : "", el("a", { class: "best-seed", href: `/runs/${t.run_id}`, text: t.seed === null ? `run ${t.run_id}` : `seed ${t.seed}` })]),
          " · ", el("a", { id: "best-compare", href: best.compare_url, text: "Compare its seeds" }))));
    }

    function renderImportance(sweep) {
      const root = clear(document.getElementById("sweep-importance"));
      const imp = sweep.importance;
      if (!imp.values) {
        root.append(el("p", { class: "muted", id: "importance-why", text: imp.why || "not computed" }));
        return;
      }
      const rows = Object.entries(imp.values).sort((a, b) => b[1] - a[1]);
      root.append(
        el("table", { class: "data compact importance", id: "importance-table" },
          el("tbody", {}, rows.map(([path, share]) => {
            const bar = el("span", { class: "importance-bar" });
            bar.style.width = `${Math.max(0, Math.min(1, share)) * 100}%`;
            return el("tr", { dataset: { path } }, el("td", { text: path }), el("td", { class: "bar-cell" }, bar),
              el("td", { class: "num share", text: `${(share * 100).toFixed(1)}%` }));
          }))),
        el("p", { class: "muted", text: `${imp.method === "fanova" ? "fANOVA (Optuna's evaluator)" : imp.method} over the ${imp.n_points} points with a score: each field's share of the metric's variance across points.` }));
    }

    // Parallel coordinates, one line per point across the swept fields, ending on its metric. Drawn as plain
    // (SVG) plotly lines on axes scaled to [0, 1], as Compare does: plotly's parcoords trace compiles its WebGL
    // shaders with eval, which the pages' Content-Security-Policy forbids.
    function renderParallel(sweep) {
      const div = document.getElementById("sweep-parallel");
      const note = document.getElementById("sweep-parallel-note");
      const drawn = sweep.points.filter((p) => (p.state === "done" || p.state === "pruned") && p.metric.center !== null);
      if (!drawn.length) {
        Plotly.purge(div);
        div.hidden = true;
        note.textContent = "Drawn once a point has ended with a value of the metric.";
        return;
      }
      div.hidden = false;
      const higher = higherIsBetter(sweep.metric);
      const axes = sweep.parameters.map((path) => fieldAxis(path, sweep.spec.parameters[path] || {}, drawn.map((p) => p.params[path])));
      const centers = drawn.map((p) => p.metric.center);
      axes.push({ path: metricLabel(sweep.metric), kind: "numeric", log: false, lo: Math.min(...centers), hi: Math.max(...centers), metric: true });
      const scales = axes.map(scaled);
      const xs = axes.map((_, i) => i);
      const done = drawn.filter((p) => p.state === "done");
      const lo = Math.min(...done.map((p) => p.metric.center));
      const hi = Math.max(...done.map((p) => p.metric.center));
      const goodness = (v) => (hi > lo ? (higher ? (v - lo) / (hi - lo) : (hi - v) / (hi - lo)) : 1);
      const bestId = sweep.best ? sweep.best.point_id : null;
      // Pruned points first, so the scored ones are drawn over them.
      const rank = (p) => (p.state === "pruned" ? -1 : goodness(p.metric.center));
      const ordered = [...drawn].sort((a, b) => rank(a) - rank(b));
      const traces = ordered.map((p) => {
        const pruned = p.state === "pruned";
        const values = [...sweep.parameters.map((path) => p.params[path]), p.metric.center];
        return {
          x: xs, y: axes.map((a, i) => scales[i].pos(values[i])), mode: "lines+markers",
          line: { color: pruned ? PRUNED_COLOR : scaleColor(goodness(p.metric.center)), width: p.id === bestId ? 3.5 : 1.8, dash: pruned ? "dot" : "solid" },
          marker: { size: 5 }, showlegend: false, name: plotlyText(pointTitle(p)),
          text: axes.map((a, i) => plotlyText(`${a.path}: ${a.metric ? `${fmtNumber(values[i])} ${intervalText(p.metric)}` : fmtValue(values[i])}`)),
          hovertemplate: `%{text}<extra>${plotlyText(`${pointTitle(p)} (${p.state})`)}</extra>`,
          meta: { kind: "sweep-point", number: p.number, state: p.state },
        };
      });
      const shapes = xs.map((x) => ({ type: "line", xref: "x", x0: x, x1: x, yref: "y", y0: 0, y1: 1, line: { color: "#9ca3af", width: 1 } }));
      const annotations = scales.flatMap((s, i) => s.ticks.map(([y, text]) => ({ xref: "x", x: i, yref: "y", y, text: plotlyText(text),
        showarrow: false, xanchor: "right", xshift: -4, font: { size: 10, color: "#374151" }, bgcolor: "rgba(255,255,255,0.7)" })));
      const labels = axes.map((a) => plotlyText(a.metric ? `${a.path} ${higher ? "↑" : "↓"}` : `${a.path}${a.log ? " (log)" : ""}`));
      Plotly.react(div, traces, plotlyLayout({
        height: 380, hovermode: "closest", shapes, annotations, showlegend: false,
        xaxis: { tickvals: xs, ticktext: labels, range: [-0.6, axes.length - 0.6], showgrid: false, zeroline: false, side: "top" },
        yaxis: { range: [-0.06, 1.06], showticklabels: false, showgrid: false, zeroline: false, fixedrange: true },
        margin: { l: 24, r: 24, t: 48, b: 16 },
      }), plotlyConfig);
      const pruned = drawn.length - done.length;
      note.textContent = `${done.length} scored point${done.length === 1 ? "" : "s"}, one line each, darker where the metric is better (the best point is the thickest)`
        + (pruned ? `; ${pruned} pruned point${pruned === 1 ? "" : "s"} dotted in grey, ending on the value it had when it was stopped` : "")
        + `. The last axis is ${metricLabel(sweep.metric)}, ${higher ? "higher" : "lower"} is better.`;
    }

    // One chart per field: each scored point's mean over seeds with its 95% interval (both the API's), at the
    // point's value of the field; where several points share a value, a dashed line joins the values' plain
    // means of the points' means, so the field's effect reads across the others.
    function renderEffects(sweep) {
      const root = document.getElementById("sweep-effects");
      const note = document.getElementById("sweep-effects-note");
      for (const div of root.querySelectorAll(".chart")) Plotly.purge(div);
      clear(root);
      const scored = sweep.points.filter((p) => p.state === "done" && p.metric.center !== null);
      const pruned = sweep.points.filter((p) => p.state === "pruned").length;
      if (!scored.length) {
        note.textContent = "Drawn once a point has ended with a score.";
        return;
      }
      note.textContent = `${scored.length} scored point${scored.length === 1 ? "" : "s"}: each dot is a point's mean over its seeds with its 95% interval`
        + (pruned ? `; the ${pruned} pruned point${pruned === 1 ? " is" : "s are"} left out (their values come from shorter training)` : "") + ".";
      const label = metricLabel(sweep.metric);
      for (const path of sweep.parameters) {
        const param = sweep.spec.parameters[path] || {};
        const axis = fieldAxis(path, param, scored.map((p) => p.params[path]));
        const div = el("div", { class: "chart effect", dataset: { path } });
        root.append(div);
        const placed = scored.map((p) => (axis.kind === "category" ? axis.index(p.params[path]) : p.params[path]));
        // Points sharing a category are spread a little around it, so their intervals do not hide each other.
        const share = new Map();
        for (const x of placed) share.set(x, (share.get(x) || 0) + 1);
        const spread = new Map();
        const xs = placed.map((x) => {
          if (axis.kind !== "category") return x;
          const n = share.get(x);
          const k = spread.get(x) || 0;
          spread.set(x, k + 1);
          return n > 1 ? x - 0.25 + (0.5 * k) / (n - 1) : x;
        });
        const traces = [{
          x: xs, y: scored.map((p) => p.metric.center), mode: "markers", type: "scatter", name: plotlyText("point (mean ± 95%)"),
          marker: { size: 7, color: "#1f77b4" },
          error_y: { type: "data", symmetric: false, thickness: 1.2, width: 3,
            array: scored.map((p) => (p.metric.high === null ? 0 : p.metric.high - p.metric.center)),
            arrayminus: scored.map((p) => (p.metric.low === null ? 0 : p.metric.center - p.metric.low)) },
          text: scored.map((p) => [`${pointTitle(p)}: ${sweep.parameters.map((q) => `${q}=${fmtValue(p.params[q])}`).join(", ")}`,
            `${fmtNumber(p.metric.center)} ${intervalText(p.metric)} n=${p.metric.n}`].map(plotlyText).join("<br>")),
          hovertemplate: "%{text}<extra></extra>", meta: { kind: "effect-points", path },
        }];
        const groups = new Map();
        scored.forEach((p, i) => {
          if (!groups.has(placed[i])) groups.set(placed[i], []);
          groups.get(placed[i]).push(p.metric.center);
        });
        if ([...groups.values()].some((g) => g.length > 1)) {
          const keys = [...groups.keys()].sort((a, b) => a - b);
          traces.push({ x: keys, y: keys.map((k) => groups.get(k).reduce((s, v) => s + v, 0) / groups.get(k).length),
            mode: "lines+markers", name: plotlyText("mean of its points"), line: { color: "#6b7280", dash: "dash", width: 1.5 },
            marker: { symbol: "diamond", size: 8, color: "#6b7280" }, hovertemplate: "%{y}<extra>mean of its points</extra>",
            meta: { kind: "effect-mean", path } });
        }
        const xaxis = axis.kind === "category"
          ? { tickvals: axis.keys.map((_, i) => i), ticktext: axis.labels.map(plotlyText), range: [-0.6, axis.keys.length - 0.4], title: { text: plotlyText(path) }, gridcolor: "#eee", zeroline: false }
          : { type: axis.log ? "log" : "linear", title: { text: plotlyText(path) }, gridcolor: "#eee", zeroline: false };
        Plotly.react(div, traces, plotlyLayout({ height: 280, hovermode: "closest", xaxis,
          yaxis: { title: { text: plotlyText(label) }, gridcolor: "#eee", zeroline: false },
          legend: { orientation: "h", y: 1.15, x: 0 }, margin: { l: 64, r: 16, t: 36, b: 48 } }), plotlyConfig);
      }
    }

    function render(sweep) {
      shown = sweep;
      renderHead(sweep);
      renderBest(sweep);
      renderImportance(sweep);
      renderPoints(sweep);
      renderParallel(sweep);
      renderEffects(sweep);
    }

    async function load() {
      let sweep;
      try {
        sweep = await request(`/api/sweeps/${sweepId}`);
      } catch (err) {
        if (err instanceof ApiError && err.status === 404 && stop) stop();
        throw err;
      }
      const text = JSON.stringify(sweep);
      if (text === last) return;
      last = text;
      render(sweep);
      // Nothing changes once the sweep has ended and its last trials have stopped: stop asking.
      const live = sweep.points.some((p) => p.trials.some((t) => LIVE_TRIALS.has(t.status)));
      if (sweep.state !== "running" && !live && stop) stop();
    }

    cancelButton.addEventListener("click", async () => {
      if (!shown) return;
      if (!confirm(`Cancel ${sweepName(shown)}? Its unfinished trials are cancelled; what they logged is kept.`)) return;
      cancelButton.disabled = true;
      try {
        const answer = await write(`/api/sweeps/${sweepId}/cancel`, {});
        flash(`${sweepName(answer)}: cancelled`, "info");
        last = JSON.stringify(answer);
        render(answer);
      } catch (err) {
        flash(`${sweepName(shown)}: ${err.message}`);
      } finally {
        cancelButton.disabled = false;
      }
    });

    stop = poll(load, 3000);
  }

  const page = document.body.dataset.page;
  if (page === "sweeps") listPage();
  else if (page === "sweep") sweepPage();
})();
