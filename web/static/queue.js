// Queue page: jobs by state (cancel, requeue) and workers with their last heartbeat, polled.
"use strict";

(() => {
  const { el, clear, request, write, poll, items, fmtAgo, fmtSteps, statusBadge, flash } = Canary;
  // Every state a job can be in, live ones first; stopped ended early on request or by its collapse policy.
  const STATES = ["running", "stopping", "queued", "failed", "cancelled", "stopped", "succeeded"];
  const CANCELLABLE = new Set(["queued", "running", "stopping"]);
  const REQUEUEABLE = new Set(["failed", "cancelled"]);
  const form = document.getElementById("queue-filters");
  let last = "";

  if (new URLSearchParams(location.search).get("status")) form.elements.status.value = new URLSearchParams(location.search).get("status");

  async function act(job, action) {
    if (action === "cancel" && !confirm(`Cancel job ${job.id} (${job.run_name || `run ${job.run_id}`})?`)) return;
    try {
      await write(`/api/jobs/${job.id}/${action}`, {});
      flash(`job ${job.id}: ${action} done`, "info");
      last = "";
      await load();
    } catch (err) {
      flash(`job ${job.id}: ${err.message}`);
    }
  }

  function jobRow(job) {
    const progress = job.total_timesteps ? `${fmtSteps(job.last_step || 0)} / ${fmtSteps(job.total_timesteps)}` : "";
    const buttons = [];
    if (CANCELLABLE.has(job.status)) buttons.push(el("button", { type: "button", class: "small danger", text: "Cancel", onclick: () => act(job, "cancel") }));
    if (REQUEUEABLE.has(job.status)) buttons.push(el("button", { type: "button", class: "small", text: "Requeue", onclick: () => act(job, "requeue") }));
    return el("tr", { dataset: { jobId: job.id } },
      el("td", { class: "num", text: String(job.id) }),
      el("td", {}, el("a", { href: `/runs/${job.run_id}`, text: job.run_name || `run ${job.run_id}` })),
      el("td", { text: job.group || "" }),
      el("td", { text: [job.algo, job.env_id].filter(Boolean).join(" · ") }),
      el("td", { class: "num", text: job.seed ?? "" }),
      el("td", {}, statusBadge(job.status), job.requested_action ? el("span", { class: "muted", text: ` (${job.requested_action} asked)` }) : ""),
      el("td", { class: "num", text: `${job.attempt ?? job.attempts + 1} of ${job.max_attempts}`, title: "attempt, counted from 1 as the worker logs it" }),
      el("td", { class: "num", text: String(job.priority) }),
      el("td", { text: job.worker_id || "" }),
      el("td", { text: progress }),
      el("td", { text: fmtAgo(job.created_at), title: job.created_at }),
      el("td", { class: "error-cell", text: job.error ? String(job.error).split("\n").slice(-1)[0] : "", title: job.error || "" }),
      el("td", { class: "actions" }, buttons),
    );
  }

  function renderJobs(jobs) {
    const root = clear(document.getElementById("jobs"));
    const counts = clear(document.getElementById("job-counts"));
    const by = new Map(STATES.map((s) => [s, []]));
    for (const job of jobs) {
      if (!by.has(job.status)) by.set(job.status, []);
      by.get(job.status).push(job);
    }
    for (const [state, list] of by) {
      counts.append(el("span", { class: "count" }, statusBadge(state), ` ${list.length}`));
      if (!list.length) continue;
      root.append(
        el("h2", { text: `${state} (${list.length})` }),
        el("div", { class: "table-wrap" }, el("table", { class: "data", dataset: { state } },
          el("thead", {}, el("tr", {}, ...["#", "run", "group", "algo · env", "seed", "state", "attempt", "priority", "worker", "progress", "queued", "error", ""].map((h) => el("th", { text: h })))),
          el("tbody", {}, list.map(jobRow)))),
      );
    }
    if (!jobs.length) root.append(el("p", { class: "empty", text: "No jobs. Submit runs on the Submit page or with `canary submit`." }));
  }

  function renderWorkers(workers) {
    const tbody = clear(document.querySelector("#workers-table tbody"));
    for (const w of workers) {
      tbody.append(el("tr", {},
        el("td", { text: w.name || w.id, title: w.id }),
        el("td", { text: w.host || "" }),
        el("td", { class: "num", text: w.pid ?? "" }),
        el("td", {}, el("span", { class: `badge ${w.alive ? "status-running" : "status-failed"}`, text: w.alive ? "alive" : "silent" })),
        el("td", { text: fmtAgo(w.last_heartbeat), title: w.last_heartbeat }),
        el("td", {}, w.current_job_id ? el("span", { text: `job ${w.current_job_id}` }) : el("span", { class: "muted", text: "idle" })),
        el("td", { text: fmtAgo(w.started_at), title: w.started_at }),
      ));
    }
    document.getElementById("workers-empty").hidden = workers.length > 0;
  }

  async function load() {
    const q = new URLSearchParams({ limit: "1000" });
    if (form.elements.status.value) q.set("status", form.elements.status.value);
    const [jobs, workers] = await Promise.all([request(`/api/jobs?${q}`), request("/api/workers")]);
    const text = JSON.stringify([jobs, workers]);
    if (text === last) return;
    last = text;
    renderJobs(items(jobs, "jobs"));
    renderWorkers(items(workers, "workers"));
  }

  form.addEventListener("change", () => {
    last = "";
    history.replaceState(null, "", form.elements.status.value ? `?status=${form.elements.status.value}` : location.pathname);
    load().catch((err) => flash(err.message));
  });
  poll(load, 3000);
})();
