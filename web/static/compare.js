// Compare page: draws exactly what GET /api/compare computed — per group the centre line, the 95% band,
// n per grid point — plus per-seed traces on demand and the time-to-threshold table.
"use strict";

(() => {
  const { el, clear, request, items, fmtNumber, fmtDuration, fmtSteps, flash, plotlyConfig, plotlyLayout, plotlyText, PALETTE, rgba,
    ApiError } = Canary;
  const form = document.getElementById("compare-form");
  const chart = document.getElementById("compare-chart");
  const FIELDS = ["run_ids", "group", "tag", "status", "metric", "group_by", "x", "center", "band", "points", "threshold", "direction"];
  const GROUP_BY_HINTS = ["group", "algo", "env.id", "env.num_envs", "seed", "sac.batch_size", "sac.policy_lr", "sac.q_lr",
    "sac.num_q", "sac.replay.kind", "ppo.num_steps", "ppo.learning_rate", "env.staggered_reset"];
  let answer = null;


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

  function traces() {
    const out = [];
    answer.groups.forEach((g, gi) => {
      const color = PALETTE[gi % PALETTE.length];
      const name = plotlyText(`${g.label} (n=${g.n_runs})`);
      for (const [a, b] of segments(g.low, g.high)) {
        const xs = g.x.slice(a, b);
        out.push({
          x: [...xs, ...xs.slice().reverse()],
          y: [...g.high.slice(a, b), ...g.low.slice(a, b).reverse()],
          fill: "toself", fillcolor: rgba(color, 0.18), line: { width: 0 }, mode: "lines",
          hoverinfo: "skip", showlegend: false, legendgroup: `g${gi}`, name: `${name} band`,
          meta: { kind: "band", group: g.label },
        });
      }
      (g.traces || []).forEach((t) => {
        out.push({
          x: g.x, y: t.y, mode: "lines", line: { color: rgba(color, 0.45), width: 1 }, legendgroup: `g${gi}`,
          showlegend: false, name: plotlyText(t.name || `run ${t.run_id}`), meta: { kind: "trace", group: g.label, run_id: t.run_id },
          hovertemplate: "%{y:.4g}",
        });
      });
      out.push({
        x: g.x, y: g.center, mode: "lines", line: { color, width: 2.2 }, name, legendgroup: `g${gi}`,
        customdata: g.n, hovertemplate: "%{y:.4g} · n=%{customdata}", meta: { kind: "center", group: g.label },
      });
      out.push({
        x: g.x, y: g.n, mode: "lines", line: { color, width: 1.2, shape: "hv" }, yaxis: "y2", legendgroup: `g${gi}`,
        showlegend: false, name: `${name} n`, hovertemplate: "n=%{y}", meta: { kind: "n", group: g.label },
      });
    });
    return out;
  }

  function drawChart() {
    const maxN = Math.max(1, ...answer.groups.map((g) => g.n_runs));
    const layout = plotlyLayout({
      height: 520,
      xaxis: { title: { text: plotlyText(xTitle()) }, gridcolor: "#eee", zeroline: false, anchor: "y2" },
      yaxis: { title: { text: plotlyText(answer.metric) }, domain: [0.27, 1], gridcolor: "#eee", zeroline: false },
      yaxis2: { title: { text: "n" }, domain: [0, 0.2], range: [0, maxN + 0.5], dtick: Math.max(1, Math.ceil(maxN / 4)), gridcolor: "#eee" },
      legend: { orientation: "h", y: 1.08, x: 0 },
      margin: { l: 64, r: 16, t: 36, b: 48 },
    });
    Plotly.react(chart, traces(), layout, plotlyConfig);
  }

  function warnings() {
    const root = clear(document.getElementById("compare-warnings"));
    for (const g of answer.groups) {
      if (g.warning) root.append(el("div", { class: "warning small-n" }, el("strong", { text: g.label }), `: ${g.warning}`));
      for (const ex of g.excluded || []) {
        root.append(el("div", { class: "warning excluded" }, el("strong", { text: g.label }), `: left out — ${ex.reason}`));
      }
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
      el("td", {}, ...g.runs.map((r, i) => [i ? ", " : "", el("a", { href: `/runs/${r.id}`, text: r.name || `run ${r.id}`, title: `run ${r.id}, seed ${r.seed ?? "?"}, ends at ${fmtX(r.x_last)}` })])),
      el("td", {}, g.warning ? el("span", { class: "badge warn", text: g.n_runs < 2 ? "no band" : "n < 5", title: g.warning }) : ""),
    ));
    root.append(el("table", { class: "data", id: "groups-table" },
      el("thead", {}, el("tr", {}, ...["group", "runs", "n per x", "seeds", ""].map((h) => el("th", { text: h })))),
      el("tbody", {}, rows)));
  }

  function thresholdTable() {
    const root = clear(document.getElementById("compare-threshold"));
    if (!answer.threshold) {
      root.append(el("p", { class: "muted", text: "Give a threshold (e.g. 0.9 for eval/success_once) to see how long each group takes to reach it." }));
      return;
    }
    const t = answer.threshold;
    root.append(el("p", { class: "muted", text: `first ${answer.x_label} at which ${answer.metric} ${t.direction === "above" ? "≥" : "≤"} ${t.value}; mean over the seeds that got there, Student-t 95% interval` }));
    const rows = answer.groups.map((g) => {
      const r = g.time_to_threshold;
      return el("tr", {},
        el("td", { text: g.label }),
        el("td", { class: "num reached", text: `${r.reached} of ${r.n_runs}` }),
        el("td", { class: "num", text: fmtX(r.mean) }),
        el("td", { class: "num", text: r.low === null ? "—" : `${fmtX(r.low)} – ${fmtX(r.high)}` }),
        el("td", { class: "notes", text: (r.notes || []).join("; ") }),
      );
    });
    root.append(el("table", { class: "data", id: "threshold-table" },
      el("thead", {}, el("tr", {}, ...["group", "reached", "mean", "95% CI", "notes"].map((h) => el("th", { text: h })))),
      el("tbody", {}, rows)));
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
    try {
      answer = await request(`/api/compare?${q}`);
    } catch (err) {
      // Runs logged by the SDK often have no rollout/update timing: fall back to env steps and say so.
      if (err instanceof ApiError && q.get("x") === "train_time" && /time\/rollout_time/.test(err.message)) {
        form.elements.x.value = "step";
        flash("These runs log no time/rollout_time and time/update_time, so there is no training-time axis: showing env steps.", "info");
        return run(true);
      }
      answer = null;
      Plotly.purge(chart);
      clear(document.getElementById("compare-groups"));
      clear(document.getElementById("compare-warnings"));
      flash(err.message);
      return;
    }
    if (!(q.get("x") === "step" && document.getElementById("flash").classList.contains("info"))) flash("");
    document.getElementById("compare-empty").hidden = true;
    document.getElementById("compare-method").textContent = `${answer.method.description} · x: ${answer.x_label}`;
    drawChart();
    warnings();
    groupsTable();
    thresholdTable();
  }

  form.addEventListener("submit", (event) => {
    event.preventDefault();
    run(true);
  });
  form.elements.center.addEventListener("change", () => {
    // The t interval belongs to the mean: switching to IQM picks its bootstrap band.
    if (form.elements.center.value === "iqm" && form.elements.band.value === "t95") form.elements.band.value = "bootstrap95";
  });

  const initial = readUrl();
  if (!initial.has("x")) form.elements.x.value = "train_time";
  run(false);
})();
