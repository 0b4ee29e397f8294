// Submit page: a form generated from the run-config JSON Schema (or a YAML/JSON editor); POST /api/jobs
// validates it and its field errors are shown next to the inputs they name. It starts from what exists: a
// tuned config from the repository's configs/ (GET /api/configs; pendulum_sac.yaml unless the URL names one
// with ?config=), or a past run's config (?from_run=ID, the run page's "Clone config").
"use strict";

(() => {
  const { el, clear, request, write, flash, items, ApiError } = Canary;
  const form = document.getElementById("submit-form");
  const fieldsRoot = document.getElementById("form-fields");
  const editor = document.getElementById("config-editor");
  const startSelect = document.getElementById("start-config");
  const startNote = document.getElementById("start-note");
  const TOP_ORDER = ["algo", "env", "total_timesteps", "name", "group", "tags", "seed", "device"];
  const OPEN_SECTIONS = new Set(["env", "sac", "ppo"]);
  const DEFAULT_CONFIG = "pendulum_sac.yaml";
  // Only when no config file is there to start from (an installed package ships none).
  const STARTER = { algo: "sac", "env.id": "Pendulum-v1" };
  const params = new URLSearchParams(location.search);
  let schema = null;
  let mode = "form";
  let configs = []; // what GET /api/configs lists
  let startText = ""; // the text the page started from (a file's YAML with its comments, or a run's config)
  let dirty = false; // whether the form was changed since it was filled

  function resolve(node) {
    if (node && node.$ref) return schema.$defs[node.$ref.split("/").pop()];
    return node;
  }

  // Unwraps `X | None` (anyOf with a null branch) into X plus a nullable flag.
  function unwrap(prop) {
    if (prop.anyOf) {
      const branches = prop.anyOf.filter((b) => b.type !== "null");
      if (branches.length === 1) return { ...resolve(branches[0]), nullable: true, default: prop.default, description: prop.description, title: prop.title };
    }
    const resolved = resolve(prop);
    return { ...resolved, default: prop.default ?? resolved.default, description: prop.description ?? resolved.description };
  }

  function kind(prop) {
    if (prop.enum) return "enum";
    if (prop.type === "object" && prop.properties) return "section";
    if (prop.type === "object") return "json";
    if (prop.type === "array") return "list";
    return prop.type || "string";
  }

  function inputFor(path, prop, required) {
    const k = kind(prop);
    const placeholder = prop.default === undefined || prop.default === null ? (required ? "required" : "") : String(prop.default);
    let input;
    if (k === "enum") {
      input = el("select", { name: path, dataset: { kind: k } },
        prop.nullable ? el("option", { value: "", text: "(none)" }) : null,
        prop.enum.map((v) => el("option", { value: v, text: v === prop.default ? `${v} (default)` : v })));
      input.value = prop.default ?? (prop.nullable ? "" : prop.enum[0]);
    } else if (k === "boolean") {
      input = el("input", { type: "checkbox", name: path, dataset: { kind: k } });
      input.checked = Boolean(prop.default);
    } else if (k === "integer" || k === "number") {
      input = el("input", { type: "number", name: path, step: k === "integer" ? "1" : "any", placeholder, dataset: { kind: k },
        min: prop.minimum ?? undefined, max: prop.maximum ?? undefined });
    } else if (k === "list") {
      const def = Array.isArray(prop.default) ? prop.default.join(",") : "";
      input = el("input", { type: "text", name: path, placeholder: def || "comma-separated", dataset: { kind: k, items: (prop.items && prop.items.type) || "string" } });
    } else if (k === "json") {
      input = el("textarea", { name: path, rows: "2", placeholder: "{}", dataset: { kind: k } });
    } else {
      input = el("input", { type: "text", name: path, placeholder, dataset: { kind: "string" } });
    }
    const title = prop.title || path.split(".").pop();
    return el("div", { class: `field${required ? " required" : ""}`, dataset: { path } },
      el("label", {}, el("span", { class: "field-name", text: path.split(".").pop(), title }), input),
      prop.description ? el("div", { class: "help", text: prop.description }) : null,
      el("div", { class: "field-error", dataset: { errorFor: path } }));
  }

  function section(path, prop) {
    const obj = resolve(prop);
    const required = new Set(obj.required || []);
    const body = el("div", { class: "field-grid" });
    for (const [name, raw] of Object.entries(obj.properties)) {
      const child = unwrap(raw);
      const childPath = path ? `${path}.${name}` : name;
      if (kind(child) === "section") body.append(section(childPath, child));
      else body.append(inputFor(childPath, child, required.has(name)));
    }
    const top = path.split(".")[0];
    const details = el("details", { class: "section", dataset: { section: path } },
      el("summary", { text: path, title: obj.description || "" }),
      obj.description ? el("p", { class: "help", text: obj.description }) : null,
      body,
      el("div", { class: "field-error", dataset: { errorFor: path } }));
    if (OPEN_SECTIONS.has(top) && !path.includes(".")) details.open = true;
    return details;
  }

  function buildForm() {
    const root = clear(fieldsRoot);
    const required = new Set(schema.required || []);
    const names = Object.keys(schema.properties).sort((a, b) => {
      const ia = TOP_ORDER.indexOf(a);
      const ib = TOP_ORDER.indexOf(b);
      return (ia < 0 ? 99 : ia) - (ib < 0 ? 99 : ib);
    });
    const basics = el("div", { class: "field-grid" });
    const sections = [];
    for (const name of names) {
      const prop = unwrap(schema.properties[name]);
      if (kind(prop) === "section") sections.push(section(name, prop));
      else basics.append(inputFor(name, prop, required.has(name)));
    }
    root.append(el("fieldset", {}, el("legend", { text: "Run" }), basics), ...sections);
    form.elements.algo.addEventListener("change", () => {
      showAlgoSection();
      offerTunedFor(form.elements.algo.value);
    });
    showAlgoSection();
  }

  function valueAt(config, path) {
    let node = config;
    for (const part of path.split(".")) {
      if (node === null || typeof node !== "object" || Array.isArray(node) || !(part in node)) return undefined;
      node = node[part];
    }
    return node;
  }

  function setInput(input, value) {
    const k = input.dataset.kind;
    if (k === "boolean") input.checked = Boolean(value);
    else if (k === "list") input.value = Array.isArray(value) ? value.join(",") : String(value);
    else if (k === "json") input.value = JSON.stringify(value);
    else input.value = String(value);
  }

  // The leaf paths of a config that no form input holds (the form would drop them).
  function notInForm(config) {
    const names = new Set([...fieldsRoot.querySelectorAll("[name]")].map((i) => i.name));
    const out = [];
    const walk = (node, prefix) => {
      for (const [key, value] of Object.entries(node)) {
        const path = prefix + key;
        if (names.has(path) || value === null) continue;
        if (value && typeof value === "object" && !Array.isArray(value) && Object.keys(value).length) walk(value, `${path}.`);
        else out.push(path);
      }
    };
    walk(config, "");
    return out;
  }

  // Fills a fresh form (the schema's defaults) with a config's values; what the form cannot hold sends the
  // page to the editor, so nothing of the config is dropped.
  function applyConfig(config, text, note) {
    buildForm();
    for (const input of fieldsRoot.querySelectorAll("[name]")) {
      const value = valueAt(config, input.name);
      if (value === undefined || value === null) continue;
      if (JSON.stringify(value) === JSON.stringify(defaultOf(input.name)) && input.dataset.kind !== "enum") continue;
      setInput(input, value);
    }
    showAlgoSection();
    startText = text;
    editor.value = text;
    dirty = false;
    const leftover = notInForm(config);
    const parts = [note];
    if (leftover.length) {
      parts.push(`The form has no field for ${leftover.slice(0, 4).join(", ")}${leftover.length > 4 ? ` and ${leftover.length - 4} more` : ""}: it opens in the YAML / JSON editor.`);
      setMode("editor");
    }
    startNote.textContent = parts.filter(Boolean).join(" ");
  }

  function applyStarter() {
    buildForm();
    for (const [path, value] of Object.entries(STARTER)) if (form.elements[path]) form.elements[path].value = value;
    showAlgoSection();
    startText = "";
    editor.value = JSON.stringify(configFromForm(), null, 2);
    dirty = false;
    startNote.textContent = "";
  }

  async function loadConfigFile(name) {
    const answer = await request(`/api/configs/${encodeURIComponent(name)}`);
    startSelect.value = name;
    const described = answer.description ? `${name}: ${answer.description}` : name;
    applyConfig(answer.config || {}, answer.text || "", described);
  }

  // A run's config as it was stored (the server filled in every default), as JSON (which is YAML too).
  async function cloneRun(id) {
    const run = await request(`/api/runs/${id}`);
    const config = run.config || {};
    startSelect.append(el("option", { value: `run:${id}`, text: `run ${id}'s config` }));
    startSelect.value = `run:${id}`;
    applyConfig(config, JSON.stringify(config, null, 2), `Cloned from run ${id}${run.name ? ` (${run.name})` : ""}: change what you want to try and queue it.`);
  }

  // Switching the algorithm offers the tuned config for the same env, when configs/ has one: loaded at once
  // if nothing was changed yet, else named so the user can choose it.
  function offerTunedFor(algo) {
    const env = form.elements["env.id"] ? form.elements["env.id"].value.trim() : "";
    const tuned = configs.find((c) => c.algo === algo && c.env_id === env);
    if (!tuned || startSelect.value === tuned.name) return;
    if (!dirty) {
      loadConfigFile(tuned.name).then(() => syncStartUrl(tuned.name)).catch((err) => flash(err.message));
    } else {
      startNote.textContent = `configs/${tuned.name} holds tuned ${algo} settings for ${env}: choose it under Start from.`;
    }
  }

  function syncStartUrl(name) {
    const q = new URLSearchParams(location.search);
    q.delete("from_run");
    if (name) q.set("config", name);
    else q.delete("config");
    history.replaceState(null, "", q.toString() ? `?${q}` : location.pathname);
  }

  function fillStartSelect() {
    clear(startSelect).append(el("option", { value: "", text: "the schema's defaults" }),
      ...configs.map((c) => el("option", { value: c.name, text: `${c.name}${c.algo || c.env_id ? ` (${[c.algo, c.env_id].filter(Boolean).join(", ")})` : ""}`, title: c.description || "" })));
  }

  // Only the chosen algorithm's section is shown (and sent): the config refuses the other one.
  function showAlgoSection() {
    const algo = form.elements.algo.value;
    for (const other of ["sac", "ppo"]) {
      const node = fieldsRoot.querySelector(`details[data-section="${other}"]`);
      if (node) node.hidden = other !== algo;
    }
  }

  function parseValue(input) {
    const k = input.dataset.kind;
    const raw = k === "boolean" ? input.checked : String(input.value).trim();
    if (k === "boolean") return raw;
    if (raw === "") return undefined;
    if (k === "integer" || k === "number") {
      const n = Number(raw);
      return Number.isFinite(n) ? n : raw; // the server names a value that is not a number
    }
    if (k === "list") {
      const parts = raw.split(",").map((s) => s.trim()).filter(Boolean);
      return input.dataset.items === "integer" || input.dataset.items === "number" ? parts.map((p) => (Number.isFinite(Number(p)) ? Number(p) : p)) : parts;
    }
    if (k === "json") {
      try {
        return JSON.parse(raw);
      } catch (_e) {
        throw new FieldError(input.name, "not valid JSON");
      }
    }
    return raw;
  }

  class FieldError extends Error {
    constructor(path, message) {
      super(message);
      this.path = path;
    }
  }

  function defaultOf(path) {
    let node = { properties: schema.properties };
    let prop = null;
    for (const part of path.split(".")) {
      const obj = resolve(node);
      prop = obj && obj.properties ? unwrap(obj.properties[part]) : null;
      if (!prop) return undefined;
      node = prop;
    }
    return prop.default;
  }

  function configFromForm() {
    const config = {};
    const algo = form.elements.algo.value;
    for (const input of fieldsRoot.querySelectorAll("[name]")) {
      const path = input.name;
      const top = path.split(".")[0];
      if ((top === "sac" || top === "ppo") && top !== algo) continue;
      const value = parseValue(input);
      if (value === undefined) continue;
      const def = defaultOf(path);
      // Defaults are left out so the stored config shows what the user chose; the server fills the rest.
      if (def !== undefined && JSON.stringify(def) === JSON.stringify(value) && !["algo"].includes(path)) continue;
      let node = config;
      const parts = path.split(".");
      for (const part of parts.slice(0, -1)) node = node[part] = node[part] || {};
      node[parts[parts.length - 1]] = value;
    }
    return config;
  }

  async function configFromEditor() {
    const text = editor.value;
    const trimmed = text.trim();
    if (trimmed.startsWith("{")) {
      try {
        return JSON.parse(trimmed);
      } catch (err) {
        throw new FieldError("_editor", `not valid JSON: ${err.message}`);
      }
    }
    try {
      return await write("/ui/parse-config", { text });  // behind the write token, like the submission
    } catch (err) {
      throw new FieldError("_editor", err.message);
    }
  }

  function clearErrors() {
    for (const node of form.querySelectorAll(".field-error")) node.textContent = "";
    for (const node of form.querySelectorAll(".invalid")) node.classList.remove("invalid");
    const list = clear(document.getElementById("submit-errors"));
    list.hidden = true;
  }

  // Puts one error next to the field its path names (or the nearest section), else in the list below.
  function showError(path, message) {
    let target = null;
    let p = path;
    while (p && !target) {
      target = form.querySelector(`.field-error[data-error-for="${CSS.escape(p)}"]`);
      if (!target) p = p.includes(".") ? p.slice(0, p.lastIndexOf(".")) : "";
    }
    if (mode === "editor" && !path.startsWith("_")) target = null;
    if (target) {
      target.textContent = target.textContent ? `${target.textContent}; ${message}` : message;
      const field = target.closest(".field, details, fieldset");
      if (field) {
        field.classList.add("invalid");
        const details = field.closest("details");
        if (details) details.open = true;
      }
      return;
    }
    const list = document.getElementById("submit-errors");
    list.hidden = false;
    list.append(el("li", {}, path ? el("code", { text: path }) : null, path ? ": " : "", message));
  }

  function showApiErrors(err) {
    const detail = err.detail;
    if (!Array.isArray(detail)) {
      showError("", err.message);
      return;
    }
    for (const d of detail) {
      const loc = (d.loc || []).filter((x) => x !== "body");
      let path;
      if (loc[0] === "config") path = loc.slice(1).filter((x) => typeof x === "string" || typeof x === "number").join(".");
      else if (loc[0] === "seeds") path = "_seeds";
      else if (loc[0] === "group") path = "_group";
      else if (loc[0] === "priority") path = "_priority";
      else path = loc.join(".");
      showError(path, d.msg);
    }
  }

  function parseSeeds() {
    const raw = form.elements._seeds.value.trim();
    if (!raw) return undefined;
    return raw.split(",").map((s) => s.trim()).filter(Boolean).map((s) => {
      if (!/^\d+$/.test(s)) throw new FieldError("_seeds", `'${s}' is not a whole number`);
      return Number(s);
    });
  }

  function showResult(jobs, group) {
    const box = document.getElementById("submit-result");
    box.hidden = false;
    clear(box).append(
      el("h2", { text: `Queued ${jobs.length} run${jobs.length === 1 ? "" : "s"}` }),
      el("ul", { id: "submitted-runs" }, jobs.map((j) => el("li", {}, el("a", { href: `/runs/${j.run_id}`, text: `run ${j.run_id}` }), ` · job ${j.id} · ${j.status}`))),
      el("p", {},
        el("a", { href: group ? `/?group=${encodeURIComponent(group)}` : "/", text: "See them in Runs" }), " · ",
        el("a", { href: "/queue", text: "Queue" }), " · ",
        el("a", { href: `/compare?run_ids=${jobs.map((j) => j.run_id).join(",")}`, text: "Compare them" })),
    );
    box.scrollIntoView({ block: "nearest" });
  }

  form.addEventListener("submit", async (event) => {
    event.preventDefault();
    clearErrors();
    flash("");
    const button = document.getElementById("submit-button");
    try {
      const config = mode === "form" ? configFromForm() : await configFromEditor();
      const body = { config };
      const seeds = parseSeeds();
      if (seeds) body.seeds = seeds;
      const group = form.elements._group.value.trim();
      if (group) body.group = group;
      const priority = form.elements._priority.value.trim();
      if (priority) body.priority = Number(priority);
      button.disabled = true;
      const answer = await write("/api/jobs", body);
      showResult(answer.jobs || [], group || config.group);
    } catch (err) {
      if (err instanceof FieldError) showError(err.path, err.message);
      else if (err instanceof ApiError && err.status === 422) showApiErrors(err);
      else showError("", err.message || String(err));
    } finally {
      button.disabled = false;
    }
  });

  function setMode(next) {
    mode = next;
    document.getElementById("tab-form").classList.toggle("active", next === "form");
    document.getElementById("tab-editor").classList.toggle("active", next === "editor");
    document.getElementById("tab-form").setAttribute("aria-selected", String(next === "form"));
    document.getElementById("tab-editor").setAttribute("aria-selected", String(next === "editor"));
    fieldsRoot.hidden = next !== "form";
    document.getElementById("editor-pane").hidden = next !== "editor";
    clearErrors();
  }
  document.getElementById("tab-form").addEventListener("click", () => setMode("form"));
  document.getElementById("tab-editor").addEventListener("click", () => {
    if (schema && mode === "form") {
      try {
        // Unchanged, the editor keeps the text the page started from (a file's comments included).
        editor.value = !dirty && startText ? startText : JSON.stringify(configFromForm(), null, 2);
      } catch (_e) {
        // Keep the editor's text when the form cannot be read yet.
      }
    }
    setMode("editor");
  });
  fieldsRoot.addEventListener("input", (event) => {
    if (event.target.name !== "algo") dirty = true;
  });
  startSelect.addEventListener("change", () => {
    const value = startSelect.value;
    if (value.startsWith("run:")) return;
    syncStartUrl(value);
    if (!value) {
      applyStarter();
      return;
    }
    loadConfigFile(value).catch((err) => flash(`Could not load ${value}: ${err.message}`));
  });

  // Where the page starts: the run to clone, the config the URL names, else the tuned Pendulum SAC config.
  async function start() {
    const [loaded, listed] = await Promise.all([
      request("/api/schema/run-config"),
      request("/api/configs").catch(() => ({ configs: [] })),
    ]);
    schema = loaded;
    configs = items(listed, "configs");
    fillStartSelect();
    const fromRun = params.get("from_run");
    const named = params.get("config");
    try {
      if (fromRun) return await cloneRun(fromRun);
      if (named) return await loadConfigFile(named);
    } catch (err) {
      flash(fromRun ? `Cannot clone run ${fromRun}: ${err.message}` : `Cannot load ${named}: ${err.message}`);
    }
    const first = configs.find((c) => c.name === DEFAULT_CONFIG) || configs.find((c) => c.algo === "sac") || configs[0];
    if (!first) return applyStarter();
    try {
      await loadConfigFile(first.name);
    } catch (_e) {
      applyStarter();
    }
  }

  start().catch((err) => {
    flash(`Could not load the run-config schema: ${err.message}. The YAML / JSON editor still works.`);
    setMode("editor");
  });
})();
