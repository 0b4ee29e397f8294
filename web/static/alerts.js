// Alerts page: every collapse alert from GET /api/alerts, newest first, each linking to its run's charts at the onset.
"use strict";

(() => {
  const { el, clear, request, poll, items, fmtSteps, fmtAgo, severityBadge, flash } = Canary;
  const form = document.getElementById("alerts-filters");
  const tbody = document.querySelector("#alerts-table tbody");
  const names = new Map();
  let last = "";

  const params = new URLSearchParams(location.search);
  for (const name of ["severity", "signature", "run_id"]) if (params.get(name)) form.elements[name].value = params.get(name);

  function filters() {
    const q = new URLSearchParams({ limit: "1000" });
    for (const name of ["severity", "signature", "run_id"]) {
      const value = form.elements[name].value.trim();
      if (value) q.set(name, value);
    }
    return q;
  }

  async function runNames(alerts) {
    const missing = [...new Set(alerts.map((a) => a.run_id))].filter((id) => !names.has(id));
    for (let i = 0; i < missing.length; i += 500) {
      const chunk = missing.slice(i, i + 500);
      const payload = await request(`/api/runs?ids=${chunk.join(",")}&limit=1000`);
      for (const run of items(payload, "runs")) names.set(run.id, run.name || `run ${run.id}`);
    }
  }

  function row(a) {
    const runName = names.get(a.run_id) || `run ${a.run_id}`;
    const key = a.evidence && typeof a.evidence.key === "string" ? `&key=${encodeURIComponent(a.evidence.key)}` : "";
    return el("tr", { class: `severity-row-${String(a.severity).replace(/[^a-z]/g, "")}` },
      el("td", { text: fmtAgo(a.created_at), title: a.created_at }),
      el("td", {}, el("a", { href: `/runs/${a.run_id}`, text: runName })),
      el("td", { class: "signature", text: a.signature }),
      el("td", {}, severityBadge(a.severity)),
      el("td", { class: "num", text: fmtSteps(a.onset_step), title: String(a.onset_step) }),
      el("td", { class: "num", text: fmtSteps(a.detected_step), title: String(a.detected_step) }),
      el("td", { class: "advice", text: a.advice || "" }),
      el("td", {}, el("details", {}, el("summary", { text: "evidence" }), el("pre", { text: JSON.stringify(a.evidence || {}, null, 2) }))),
      el("td", {}, el("a", { class: "onset-link", href: `/runs/${a.run_id}?at=${a.onset_step}${key}#alerts`, text: "chart at onset" })),
    );
  }

  async function load() {
    const alerts = items(await request(`/api/alerts?${filters()}`), "alerts");
    await runNames(alerts);
    const text = JSON.stringify(alerts);
    if (text === last) return;
    last = text;
    // The API answers newest first; keep that order even if it ever changes.
    alerts.sort((a, b) => (Canary.parseTime(b.created_at) || 0) - (Canary.parseTime(a.created_at) || 0) || b.id - a.id);
    const frag = document.createDocumentFragment();
    for (const a of alerts) frag.append(row(a));
    clear(tbody).append(frag);
    document.getElementById("alerts-empty").hidden = alerts.length > 0;
    document.getElementById("alerts-count").textContent = `${alerts.length} alert${alerts.length === 1 ? "" : "s"}`;
    const sigs = [...new Set(alerts.map((a) => a.signature))].sort();
    clear(document.getElementById("signature-list")).append(...sigs.map((s) => el("option", { value: s })));
    flash("");
  }

  form.addEventListener("input", () => {
    last = "";
    const q = filters();
    q.delete("limit");
    history.replaceState(null, "", q.toString() ? `?${q}` : location.pathname);
    load().catch((err) => flash(err.message));
  });
  form.addEventListener("submit", (e) => e.preventDefault());
  poll(load, 5000);
})();
