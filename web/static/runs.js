// Runs page: the table of runs from GET /api/runs, filtered by the server, sorted here, polled for updates.
// Config fields chosen by the user are columns (a hyperparameter table) that filter the table too; they, the
// filters and the sort are kept in the URL, so a view can be shared. A run's name and tags are edited in place.
"use strict";

(() => {
  const { el, clear, request, write, poll, items, fmtNumber, fmtAgo, flash, ApiError } = Canary;
  const { flatten, fmtExact } = RunCharts;
  const PAGE = 1000;
  const SERVER_FILTERS = ["project", "q", "status", "group", "tag"];
  // The headline return, whichever library logged it: Canary's evaluation, SB3's rollout mean, CleanRL's
  // episodic return, then Canary's training return.
  const RETURN_KEYS = ["eval/return", "rollout/ep_rew_mean", "charts/episodic_return", "train/return"];
  // The series the table shows; the API is asked for these latest values and the chosen config fields only,
  // so a thousand runs come as a few columns each, not as every config and series in full.
  const METRIC_KEYS = ["eval/success_once", "time/sps", ...RETURN_KEYS];
  const form = document.getElementById("runs-filters");
  const projectSelect = document.getElementById("project-select");
  const columnsForm = document.getElementById("config-columns");
  const columnInput = document.getElementById("column-add");
  const chips = document.getElementById("column-chips");
  const table = document.getElementById("runs-table");
  const tbody = table.querySelector("tbody");
  const selected = new Set();
  let runs = [];
  let lastPayload = "";
  let sort = { key: "id", dir: -1 };
  let columns = []; // [{path, filter}] in the order chosen
  let editing = null; // the id of the run whose name and tags are being edited: polling leaves its row alone
  let renderPending = false;
  const configRows = new WeakMap(); // run -> Map(path -> value), computed once per payload

  const params = new URLSearchParams(location.search);
  for (const name of SERVER_FILTERS) {
    if (params.get(name)) {
      if (name === "project") projectSelect.append(el("option", { value: params.get(name), text: params.get(name) }));
      form.elements[name].value = params.get(name);
    }
  }
  if (params.get("sort")) {
    const raw = params.get("sort");
    sort = { key: raw.replace(/^-/, ""), dir: raw.startsWith("-") ? -1 : 1 };
  }
  for (const path of (params.get("cols") || "").split(",").map((s) => s.trim()).filter(Boolean)) {
    if (!columns.some((c) => c.path === path)) columns.push({ path, filter: params.get(`f.${path}`) || "" });
  }

  function filters() {
    const out = new URLSearchParams();
    for (const name of SERVER_FILTERS) {
      const value = form.elements[name].value.trim();
      if (value) out.set(name, value);
    }
    return out;
  }

  function configOf(run) {
    let rows = configRows.get(run);
    if (!rows) {
      rows = new Map(flatten(run.config || {}));
      configRows.set(run, rows);
    }
    return rows;
  }

  function latestValue(run, key) {
    const raw = run.latest ? run.latest[key] : undefined;
    if (raw === undefined || raw === null) return null;
    return typeof raw === "object" ? Canary.numeric(raw.value) : Canary.numeric(raw);
  }

  // {key, value} of the run's headline return, or null when it logs none of the known return keys.
  function headlineReturn(run) {
    for (const key of RETURN_KEYS) {
      const value = latestValue(run, key);
      if (value !== null) return { key, value };
    }
    return null;
  }

  function sortValue(run, key) {
    if (key.startsWith("m:")) return latestValue(run, key.slice(2));
    if (key.startsWith("c:")) {
      const value = configOf(run).get(key.slice(2));
      return value === undefined || value === null ? null : typeof value === "number" ? value : fmtExact(value);
    }
    if (key === "return") {
      const found = headlineReturn(run);
      return found ? found.value : null;
    }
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
    return String(va).localeCompare(String(vb), undefined, { numeric: true }) * sort.dir || a.id - b.id;
  }

  // A column filter: "512" or "256, 512" (any of these values), ">= 256", "< 1e-3", "!= sac" (a comparison).
  // Values compare as numbers when both sides are numbers, else as text, case-insensitively.
  function matcher(text) {
    const expr = text.trim();
    if (!expr) return null;
    const op = /^(>=|<=|!=|>|<|=)\s*(.*)$/.exec(expr);
    const asNumber = (v) => (typeof v === "number" ? v : v !== "" && Number.isFinite(Number(v)) ? Number(v) : null);
    const same = (value, want) => {
      const a = asNumber(value);
      const b = asNumber(want);
      return a !== null && b !== null ? a === b : String(value).toLowerCase() === String(want).toLowerCase();
    };
    if (op) {
      const [, sign, rhs] = op;
      const want = rhs.trim();
      return (value) => {
        if (value === undefined) return false;
        if (sign === "=") return same(fmtCell(value), want);
        if (sign === "!=") return !same(fmtCell(value), want);
        const a = asNumber(value);
        const b = asNumber(want);
        if (a === null || b === null) return false;
        return { ">": a > b, "<": a < b, ">=": a >= b, "<=": a <= b }[sign];
      };
    }
    const options = expr.split(",").map((s) => s.trim()).filter(Boolean);
    return (value) => value !== undefined && options.some((want) => same(typeof value === "number" ? value : fmtCell(value), want));
  }

  function fmtCell(value) {
    return typeof value === "string" ? value : fmtExact(value);
  }

  function visibleRuns() {
    const tests = columns.map((c) => [c.path, matcher(c.filter)]).filter(([, test]) => test);
    if (!tests.length) return runs;
    return runs.filter((run) => tests.every(([path, test]) => test(configOf(run).get(path))));
  }

  // A thousand rows are copies of one row built once per render (cloneNode), each then filled with its run's
  // text and attributes: building every row's 25 elements through el() one attribute at a time cost several
  // times more. The prototype holds what most rows have (a status badge, a progress bar, no alerts), so one
  // deep clone makes them and a row only changes what differs. Text goes in through textContent only.
  const TAG = el("span", { class: "tag" });
  const ALERTS = el("a", { class: "badge alert-badge", title: "collapse alerts" });

  function rowPrototype() {
    return el("tr", {},
      el("td", { class: "check" }, el("input", { type: "checkbox", class: "select-run" })),
      el("td", { class: "num" }, el("a")),
      // A span, not a button, and one listener on the table for all: a thousand rows stay cheap to lay out.
      // The pencil before the tags: many or long tags are cut off at the cell's edge, the pencil never is.
      el("td", { class: "name" }, el("a", { class: "run-name" }),
        el("span", { class: "edit-run", role: "button", tabindex: "0", text: "✎", title: "edit name and tags" })),
      el("td", { class: "project" }), el("td"), el("td"), el("td"),
      columns.map(() => el("td", { class: "config-col" })),
      el("td", {}, el("span", { class: "badge" })),
      el("td", {}, el("div", { class: "progress" }, el("div", { class: "bar" })), el("span", { class: "progress-text" })),
      el("td", { class: "num" }), el("td", { class: "num return" }), el("td", { class: "num" }),
      el("td", { class: "num" }, el("span", { class: "muted", text: "0" })), el("td"));
  }

  function setText(node, value) {
    if (value) node.textContent = value;
  }

  function fillProgress(cell, run) {
    if (run.progress === null || run.progress === undefined) {
      cell.className = "muted";
      cell.textContent = "—";
      return;
    }
    const pct = Math.round(run.progress * 100);
    const bar = cell.firstChild;
    bar.title = `${run.last_step ?? 0} / ${run.total_timesteps ?? "?"} steps`;
    bar.firstChild.style.width = `${pct}%`;
    cell.lastChild.textContent = `${pct}%`;
  }

  // The same badge as Canary.statusBadge, filled in place in the prototype's.
  function fillStatus(badge, status) {
    badge.className = `badge status-${String(status || "unknown").replace(/[^a-z_]/g, "")}`;
    badge.textContent = status || "?";
  }

  function fillConfig(cell, run, path) {
    const value = configOf(run).get(path);
    if (value === undefined) {
      cell.className = "config-col muted";
      cell.textContent = "—";
      cell.title = `no ${path} in this run's config`;
      return;
    }
    if (typeof value === "number") cell.className = "config-col num";
    cell.textContent = fmtExact(value);
    cell.dataset.path = path;
  }

  function row(run, prototype) {
    const tr = prototype.cloneNode(true);
    tr.dataset.runId = run.id;
    const href = `/runs/${run.id}`;
    const [check, idCell, name, project, group, algo, env, ...rest] = tr.children;
    const box = check.firstChild;
    box.setAttribute("value", run.id);
    box.setAttribute("aria-label", `select run ${run.id}`);
    box.checked = selected.has(run.id);
    idCell.firstChild.setAttribute("href", href);
    idCell.firstChild.textContent = String(run.id);
    const link = name.firstChild;
    link.setAttribute("href", href);
    link.textContent = run.name || `run ${run.id}`;
    if (run.notes) link.title = run.notes;
    link.nextSibling.setAttribute("aria-label", `edit run ${run.id}`);
    for (const tag of run.tags || []) {
      const span = TAG.cloneNode(false);
      span.textContent = tag;
      name.append(span);
    }
    setText(project, run.project);
    setText(group, run.group);
    setText(algo, run.algo);
    setText(env, run.env_id);
    columns.forEach((c, i) => fillConfig(rest[i], run, c.path));
    const [status, progress, success, ret, sps, alerts, created] = rest.slice(columns.length);
    fillStatus(status.firstChild, run.status);
    fillProgress(progress, run);
    for (const [cell, key] of [[success, "eval/success_once"], [sps, "time/sps"]]) {
      const value = latestValue(run, key);
      if (value !== null) cell.textContent = fmtNumber(value);
    }
    const found = headlineReturn(run);
    if (found) {
      ret.textContent = fmtNumber(found.value);
      ret.title = found.key;
      ret.dataset.key = found.key;
    }
    if (run.alerts_count) {
      const badge = ALERTS.cloneNode(false);
      badge.setAttribute("href", `${href}#alerts`);
      badge.textContent = String(run.alerts_count);
      alerts.firstChild.replaceWith(badge);
    }
    setText(created, fmtAgo(run.created_at));
    if (run.created_at) created.title = run.created_at;
    return tr;
  }

  // Rows past the first screens are laid out only when scrolled near (content-visibility on their cells,
  // styled in runs.html): laying out all of a thousand rows' 15,000 cells at once was most of the page's time.
  // The cell with the longest text in each column is always laid out, so the columns are as wide from the
  // start as when every row has been drawn. Until the table is first drawn those cells are hidden, not auto:
  // the browser watches every auto cell for coming near the screen, and setting up that watch over 15,000
  // cells took longer than drawing the first screen. Once the table is on screen and the browser is idle
  // they turn auto (found by find-in-page, laid out when scrolled near), as they were before.
  const EAGER_ROWS = 60;
  function markFarRows(rows) {
    const widest = []; // per column: [text length, cell]
    rows.forEach((tr, i) => {
      const cells = tr.children;
      for (let c = 0; c < cells.length; c++) {
        const length = cells[c].textContent.length;
        if (!widest[c] || length > widest[c][0]) widest[c] = [length, cells[c]];
      }
      if (i >= EAGER_ROWS) tr.classList.add("far");
    });
    for (const [, cell] of widest) cell.classList.add("widest");
  }

  const whenIdle = window.requestIdleCallback || ((then) => setTimeout(then, 50));
  let drawn = 0; // which render's rows are in tbody: an older render's callback must not settle a newer one's
  // Called before new rows replace the old: far cells wait hidden only while the rows past the eager ones are
  // well off screen (a person scrolled down the table sees those rows drawn at once, as before), and turn
  // auto at the first scroll if that comes before the browser is idle.
  function settleAfterDraw() {
    const mine = ++drawn;
    const next = tbody.rows[EAGER_ROWS];
    const offScreen = next ? next.getBoundingClientRect().top > 2 * window.innerHeight : window.scrollY === 0;
    if (!offScreen) {
      tbody.classList.add("drawn");
      return;
    }
    tbody.classList.remove("drawn");
    const settle = () => {
      if (mine === drawn) tbody.classList.add("drawn");
    };
    window.addEventListener("scroll", settle, { once: true, passive: true });
    requestAnimationFrame(() => whenIdle(settle, { timeout: 2000 }));
  }

  // The config columns' headers, right after Env, each sortable like the others.
  function renderHead() {
    for (const th of table.querySelectorAll("th.config-col")) th.remove();
    const env = document.getElementById("th-env");
    const heads = columns.map((c) => el("th", { class: "config-col", dataset: { sort: `c:${c.path}`, path: c.path }, text: c.path,
      title: c.filter ? `${c.path}, filtered: ${c.filter}` : c.path }));
    env.after(...heads);
  }

  function renderChips() {
    clear(chips);
    for (const column of columns) {
      const filter = el("input", { type: "text", class: "column-filter", value: column.filter, size: "10",
        placeholder: "filter: 512, >=256", "aria-label": `filter ${column.path}`, dataset: { path: column.path } });
      filter.addEventListener("input", () => {
        column.filter = filter.value;
        syncUrl();
        render();
      });
      const remove = el("button", { type: "button", class: "small column-remove", text: "×", title: `remove the ${column.path} column`,
        "aria-label": `remove column ${column.path}`, onclick: () => removeColumn(column.path) });
      chips.append(el("span", { class: "chip", dataset: { path: column.path } }, el("span", { class: "chip-name", text: column.path }), filter, remove));
    }
  }

  function render() {
    if (editing !== null) {
      renderPending = true; // a poll must not throw away what is being typed
      return;
    }
    renderPending = false;
    const shown = visibleRuns();
    const sorted = [...shown].sort(compare);
    const frag = document.createDocumentFragment();
    const prototype = rowPrototype();
    const rows = sorted.map((run) => row(run, prototype));
    markFarRows(rows);
    frag.append(...rows);
    settleAfterDraw();
    clear(tbody).append(frag);
    document.getElementById("runs-empty").hidden = shown.length > 0;
    for (const th of table.querySelectorAll("th[data-sort]")) {
      th.classList.toggle("sorted-asc", th.dataset.sort === sort.key && sort.dir === 1);
      th.classList.toggle("sorted-desc", th.dataset.sort === sort.key && sort.dir === -1);
    }
    const groups = [...new Set(runs.map((r) => r.group).filter(Boolean))].sort();
    clear(document.getElementById("groups-list")).append(...groups.map((g) => el("option", { value: g })));
    document.getElementById("runs-shown").textContent = shown.length === runs.length ? "" : `${shown.length} shown by the column filters`;
    updateSelection();
  }

  function updateSelection() {
    const shownIds = new Set([...tbody.querySelectorAll("tr[data-run-id]")].map((tr) => Number(tr.dataset.runId)));
    for (const id of [...selected]) if (!shownIds.has(id)) selected.delete(id);
    const button = document.getElementById("compare-selected");
    button.disabled = selected.size === 0;
    button.textContent = selected.size ? `Compare selected (${selected.size})` : "Compare selected";
  }

  // The config fields the runs matching the filters hold, offered when a column is being picked: their
  // configs in full are asked for then, once per filter, not with every poll.
  let offered = { query: null, paths: [] };
  async function offerPaths() {
    const query = filters();
    query.set("limit", String(PAGE));
    query.set("latest", "");
    if (offered.query !== query.toString()) {
      const paths = new Set();
      for (const run of items(await request(`/api/runs?${query}`), "runs")) {
        for (const [path] of flatten(run.config || {})) paths.add(path);
      }
      offered = { query: query.toString(), paths: [...paths].sort() };
    }
    const have = new Set(columns.map((c) => c.path));
    clear(document.getElementById("config-paths")).append(...offered.paths.filter((p) => !have.has(p)).map((p) => el("option", { value: p })));
  }

  function columnsChanged() {
    syncUrl();
    renderChips();
    renderHead();
    lastPayload = "";
    load().catch((err) => flash(err.message));
  }

  function addColumn(path) {
    const clean = path.trim();
    if (!clean) return;
    if (!columns.some((c) => c.path === clean)) columns.push({ path: clean, filter: "" });
    columnInput.value = "";
    if (offered.paths.length && !offered.paths.includes(clean)) flash(`No run shown has ${clean} in its config.`, "info");
    columnsChanged();
  }

  function removeColumn(path) {
    columns = columns.filter((c) => c.path !== path);
    if (sort.key === `c:${path}`) sort = { key: "id", dir: -1 };
    columnsChanged();
  }

  // Name and tags become inputs in the run's row; Enter saves (PATCH /api/runs/{id}), Escape leaves it as it was.
  function startEdit(run) {
    if (editing !== null) finishEdit();
    editing = run.id;
    const cell = tbody.querySelector(`tr[data-run-id="${run.id}"] td.name`);
    if (!cell) return;
    const name = el("input", { type: "text", name: "name", value: run.name || "", placeholder: `run ${run.id}`, size: "18", "aria-label": "name" });
    const tags = el("input", { type: "text", name: "tags", value: (run.tags || []).join(", "), placeholder: "tags, comma-separated", size: "18", "aria-label": "tags" });
    const error = el("div", { class: "field-error edit-error" });
    const editor = el("form", { class: "run-edit", dataset: { runId: run.id } },
      name, tags,
      el("button", { type: "submit", class: "small primary", text: "Save" }),
      el("button", { type: "button", class: "small edit-cancel", text: "Cancel", onclick: () => finishEdit() }),
      error);
    editor.addEventListener("submit", (event) => {
      event.preventDefault();
      saveEdit(run, name.value, tags.value, error);
    });
    editor.addEventListener("keydown", (event) => {
      if (event.key === "Escape") finishEdit();
    });
    clear(cell).append(editor);
    name.focus();
    name.select();
  }

  function finishEdit() {
    editing = null;
    render();
  }

  async function saveEdit(run, nameText, tagsText, error) {
    // An empty name clears it (the run is shown as "run N" again); the API refuses an empty string.
    const body = {
      name: nameText.trim() || null,
      tags: tagsText.split(",").map((t) => t.trim()).filter(Boolean),
    };
    error.textContent = "";
    try {
      const updated = await write(`/api/runs/${run.id}`, body, "PATCH");
      runs = runs.map((r) => (r.id === run.id ? updated : r));
      lastPayload = "";
      finishEdit();
      flash("");
    } catch (err) {
      error.textContent = err instanceof ApiError ? err.message : String(err.message || err);
    }
  }

  async function loadProjects() {
    const payload = await request("/api/projects");
    const names = items(payload, "projects").map((p) => p.name);
    const current = projectSelect.value;
    if (current && !names.includes(current)) names.push(current);
    const have = [...projectSelect.options].slice(1).map((o) => o.value);
    if (JSON.stringify(have) === JSON.stringify(names)) return;
    clear(projectSelect).append(el("option", { value: "", text: "all projects" }), ...names.map((n) => el("option", { value: n, text: n })));
    projectSelect.value = current;
  }

  let loadSeq = 0; // an answer to an older load (other filters or columns) must not overwrite a newer one
  async function load() {
    const seq = ++loadSeq;
    const query = filters();
    query.set("limit", String(PAGE));
    query.set("config", columns.map((c) => c.path).join(","));
    query.set("latest", METRIC_KEYS.join(","));
    let all = [];
    let total = 0;
    const projects = loadProjects().catch((err) => flash(`Could not list the projects: ${err.message}`));
    for (let offset = 0; ; offset += PAGE) {
      query.set("offset", String(offset));
      const payload = await request(`/api/runs?${query}`);
      const page = items(payload, "runs");
      total = payload && typeof payload.total === "number" ? payload.total : page.length;
      all = all.concat(page);
      if (page.length < PAGE || all.length >= total) break;
    }
    await projects;
    if (seq !== loadSeq) return;
    const text = JSON.stringify(all);
    if (text === lastPayload) {
      if (renderPending) render();
      return;
    }
    lastPayload = text;
    runs = all;
    document.getElementById("runs-count").textContent = `${total} run${total === 1 ? "" : "s"}`;
    flash("");
    render();
  }

  function syncUrl() {
    const query = filters();
    if (!(sort.key === "id" && sort.dir === -1)) query.set("sort", `${sort.dir < 0 ? "-" : ""}${sort.key}`);
    if (columns.length) query.set("cols", columns.map((c) => c.path).join(","));
    for (const c of columns) if (c.filter.trim()) query.set(`f.${c.path}`, c.filter.trim());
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

  columnsForm.addEventListener("submit", (event) => {
    event.preventDefault();
    addColumn(columnInput.value);
  });
  columnInput.addEventListener("focus", () => offerPaths().catch((err) => flash(`Could not list config fields: ${err.message}`)));
  tbody.addEventListener("change", (event) => {
    const box = event.target.closest("input.select-run");
    if (!box) return;
    if (box.checked) selected.add(Number(box.value));
    else selected.delete(Number(box.value));
    updateSelection();
  });
  const editFromTable = (event) => {
    const pencil = event.target.closest(".edit-run");
    if (!pencil || (event.type === "keydown" && event.key !== "Enter" && event.key !== " ")) return;
    event.preventDefault();
    const run = runs.find((r) => r.id === Number(pencil.closest("tr").dataset.runId));
    if (run) startEdit(run);
  };
  tbody.addEventListener("click", editFromTable);
  tbody.addEventListener("keydown", editFromTable);

  table.querySelector("thead").addEventListener("click", (event) => {
    const th = event.target.closest("th[data-sort]");
    if (!th) return;
    const key = th.dataset.sort;
    const ascending = key === "name" || key === "group" || key === "project" || key.startsWith("c:");
    sort = { key, dir: sort.key === key ? -sort.dir : (ascending ? 1 : -1) };
    syncUrl();
    render();
  });

  document.getElementById("select-all").addEventListener("change", (event) => {
    for (const run of visibleRuns()) {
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

  renderChips();
  renderHead();
  syncUrl();
  poll(load, 5000);
})();
