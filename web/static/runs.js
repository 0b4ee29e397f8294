// Runs page: the table of runs from GET /api/runs, filtered by the server, sorted here, polled for updates.
"use strict";

(() => {
  const { el, clear, request, poll, items, fmtNumber, fmtAgo, statusBadge, flash } = Canary;
  const PAGE = 1000;
  const form = document.getElementById("runs-filters");
  const tbody = document.querySelector("#runs-table tbody");
  const selected = new Set();
  let runs = [];
  let lastPayload = "";
  let sort = { key: "id", dir: -1 };

  const params = new URLSearchParams(location.search);
  for (const name of ["q", "status", "group", "tag"]) {
    if (params.get(name)) form.elements[name].value = params.get(name);
  }
  if (params.get("sort")) {
    const raw = params.get("sort");
    sort = { key: raw.replace(/^-/, ""), dir: raw.startsWith("-") ? -1 : 1 };
  }

  function filters() {
    const out = new URLSearchParams();
    for (const name of ["q", "status", "group", "tag"]) {
      const value = form.elements[name].value.trim();
      if (value) out.set(name, value);
    }
    return out;
  }

  function latestValue(run, key) {
    const raw = run.latest ? run.latest[key] : undefined;
    if (raw === undefined || raw === null) return null;
    return typeof raw === "object" ? Canary.numeric(raw.value) : Canary.numeric(raw);
  }

  function sortValue(run, key) {
    if (key.startsWith("m:")) return latestValue(run, key.slice(2));
    const value = run[key];
    return value === undefined ? null : value;
  }

  function compare(a, b) {
    const va = sortValue(a, sort.key);
    const vb = sortValue(b, sort.key);
    // Missing values sort last in either direction.
    if (va === null || Number.isNaN(va)) return vb === null || Number.isNaN(vb) ? a.id - b.id : 1;
    if (vb === null || Number.isNaN(vb)) return -1;
    if (typeof va === "number" && typeof vb === "number") return (va - vb) * sort.dir || a.id - b.id;
    return String(va).localeCompare(String(vb)) * sort.dir || a.id - b.id;
  }

  function progressCell(run) {
    if (run.progress === null || run.progress === undefined) return el("td", { class: "muted", text: "—" });
    const pct = Math.round(run.progress * 100);
    const bar = el("div", { class: "progress", title: `${run.last_step ?? 0} / ${run.total_timesteps ?? "?"} steps` },
      el("div", { class: "bar", style: `width:${pct}%` }));
    return el("td", {}, bar, el("span", { class: "progress-text", text: `${pct}%` }));
  }

  function metricCell(run, key) {
    const value = latestValue(run, key);
    return el("td", { class: "num", text: value === null ? "" : fmtNumber(value) });
  }

  function row(run) {
    const box = el("input", { type: "checkbox", class: "select-run", value: run.id, "aria-label": `select run ${run.id}` });
    box.checked = selected.has(run.id);
    box.addEventListener("change", () => {
      if (box.checked) selected.add(run.id);
      else selected.delete(run.id);
      updateSelection();
    });
    const alerts = run.alerts_count
      ? el("a", { class: "badge alert-badge", href: `/runs/${run.id}#alerts`, text: String(run.alerts_count), title: "collapse alerts" })
      : el("span", { class: "muted", text: "0" });
    const tags = (run.tags || []).map((t) => el("span", { class: "tag", text: t }));
    return el("tr", { dataset: { runId: run.id } },
      el("td", { class: "check" }, box),
      el("td", { class: "num" }, el("a", { href: `/runs/${run.id}`, text: String(run.id) })),
      el("td", { class: "name" }, el("a", { class: "run-name", href: `/runs/${run.id}`, text: run.name || `run ${run.id}` }), tags),
      el("td", { text: run.group || "" }),
      el("td", { text: run.algo || "" }),
      el("td", { text: run.env_id || "" }),
      el("td", {}, statusBadge(run.status)),
      progressCell(run),
      metricCell(run, "eval/success_once"),
      metricCell(run, "eval/return"),
      metricCell(run, "time/sps"),
      el("td", { class: "num" }, alerts),
      el("td", { text: fmtAgo(run.created_at), title: run.created_at || "" }),
    );
  }

  function render() {
    const sorted = [...runs].sort(compare);
    const frag = document.createDocumentFragment();
    for (const run of sorted) frag.append(row(run));
    clear(tbody).append(frag);
    document.getElementById("runs-empty").hidden = runs.length > 0;
    for (const th of document.querySelectorAll("#runs-table th[data-sort]")) {
      th.classList.toggle("sorted-asc", th.dataset.sort === sort.key && sort.dir === 1);
      th.classList.toggle("sorted-desc", th.dataset.sort === sort.key && sort.dir === -1);
    }
    const groups = [...new Set(runs.map((r) => r.group).filter(Boolean))].sort();
    clear(document.getElementById("groups-list")).append(...groups.map((g) => el("option", { value: g })));
    updateSelection();
  }

  function updateSelection() {
    for (const id of [...selected]) if (!runs.some((r) => r.id === id)) selected.delete(id);
    const button = document.getElementById("compare-selected");
    button.disabled = selected.size === 0;
    button.textContent = selected.size ? `Compare selected (${selected.size})` : "Compare selected";
  }

  async function load() {
    const query = filters();
    query.set("limit", String(PAGE));
    let all = [];
    let total = 0;
    for (let offset = 0; ; offset += PAGE) {
      query.set("offset", String(offset));
      const payload = await request(`/api/runs?${query}`);
      const page = items(payload, "runs");
      total = payload && typeof payload.total === "number" ? payload.total : page.length;
      all = all.concat(page);
      if (page.length < PAGE || all.length >= total) break;
    }
    const text = JSON.stringify(all);
    if (text === lastPayload) return;
    lastPayload = text;
    runs = all;
    document.getElementById("runs-count").textContent = `${total} run${total === 1 ? "" : "s"}`;
    flash("");
    render();
  }

  function syncUrl() {
    const query = filters();
    if (!(sort.key === "id" && sort.dir === -1)) query.set("sort", `${sort.dir < 0 ? "-" : ""}${sort.key}`);
    const text = query.toString();
    history.replaceState(null, "", text ? `?${text}` : location.pathname);
    const api = filters();
    document.getElementById("runs-json").setAttribute("href", `/api/runs${api.toString() ? `?${api}` : ""}`);
  }

  let debounce = null;
  form.addEventListener("input", () => {
    clearTimeout(debounce);
    debounce = setTimeout(() => {
      syncUrl();
      lastPayload = "";
      load().catch((err) => flash(err.message));
    }, 250);
  });
  form.addEventListener("submit", (event) => event.preventDefault());
  document.getElementById("filters-clear").addEventListener("click", () => {
    form.reset();
    form.dispatchEvent(new Event("input"));
  });

  for (const th of document.querySelectorAll("#runs-table th[data-sort]")) {
    th.addEventListener("click", () => {
      const key = th.dataset.sort;
      sort = { key, dir: sort.key === key ? -sort.dir : (key === "name" || key === "group" ? 1 : -1) };
      syncUrl();
      render();
    });
  }

  document.getElementById("select-all").addEventListener("change", (event) => {
    for (const run of runs) {
      if (event.target.checked) selected.add(run.id);
      else selected.delete(run.id);
    }
    render();
  });

  document.getElementById("compare-selected").addEventListener("click", () => {
    if (selected.size) location.href = `/compare?run_ids=${[...selected].sort((a, b) => a - b).join(",")}`;
  });
  document.getElementById("compare-filter").addEventListener("click", () => {
    const query = new URLSearchParams();
    for (const name of ["group", "tag", "status"]) {
      const value = form.elements[name].value.trim();
      if (value) query.set(name, value);
    }
    if (![...query.keys()].length) {
      flash("Choose a group, tag or status filter first, or select runs.", "info");
      return;
    }
    location.href = `/compare?${query}`;
  });

  syncUrl();
  poll(load, 5000);
})();
