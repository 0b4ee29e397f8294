// What the dashboard knows about metric names: which series lead (returns and success), each one's unit, and
// how its values read. Canary's, Stable-Baselines3's and CleanRL's names alike. Plain functions, no DOM.
"use strict";

const MetricNames = (() => {
  // Returns and success lead, as on every tracker a researcher knows; then episode lengths; then the rest.
  const PREFIX_ORDER = ["eval", "rollout", "charts", "train", "losses", "time"];
  const HEADLINE = ["eval/success_once", "eval/return", "rollout/ep_rew_mean", "charts/episodic_return", "train/return"];
  const SECONDARY = ["eval/episode_len", "rollout/ep_len_mean", "charts/episodic_length", "train/episode_len", "time/sps", "time/fps"];

  function leafOf(key) {
    return key.slice(key.lastIndexOf("/") + 1);
  }

  function keyRank(key) {
    const leaf = leafOf(key);
    if (/success/.test(leaf)) return 0;
    if (/return|ep_rew|reward/.test(leaf)) return 1;
    if (/ep_len|episode_len|episodic_length/.test(leaf)) return 2;
    return 3;
  }

  function byRank(a, b) {
    return keyRank(a) - keyRank(b) || a.localeCompare(b);
  }

  // Prefix groups ordered by the best-ranked series they hold, then by the usual order of prefixes.
  function orderPrefixes(byPrefix) {
    const place = (p) => (PREFIX_ORDER.includes(p) ? PREFIX_ORDER.indexOf(p) : 99);
    const best = (p) => Math.min(...byPrefix.get(p).map(keyRank));
    return [...byPrefix.keys()].sort((a, b) => best(a) - best(b) || place(a) - place(b) || a.localeCompare(b));
  }

  // The headline series of a run (its return or success) and up to four others worth a glance.
  function headlineKeys(names) {
    const have = new Set(names);
    const lead = HEADLINE.find((k) => have.has(k)) || [...names].sort(byRank).find((k) => keyRank(k) <= 1);
    if (!lead) return [];
    const rest = [...HEADLINE, ...SECONDARY].filter((k) => k !== lead && have.has(k));
    return [lead, ...rest].slice(0, 5);
  }

  function unitOf(key) {
    const leaf = leafOf(key);
    if (/^(sps|fps)$|steps_per_s/.test(leaf)) return "steps/s";
    if (/ep_len|episode_len|episodic_length|timesteps$/.test(leaf)) return "steps";
    if (/(_time|time_elapsed)$/.test(leaf)) return "s";
    return "";
  }

  function isFraction(key) {
    return /success/.test(leafOf(key));
  }

  // A metric's value as it reads in a header: a success rate as a percentage, others with their unit.
  function fmtValue(key, value) {
    if (value === null || value === undefined) return "—";
    if (typeof value === "string") return value; // "NaN", "Infinity" as the API spells them
    if (!Number.isFinite(value)) return String(value);
    if (isFraction(key) && value >= 0 && value <= 1) return `${Number((value * 100).toPrecision(3))}%`;
    const unit = unitOf(key);
    return unit ? `${Canary.fmtNumber(value)} ${unit}` : Canary.fmtNumber(value);
  }

  // Plotly's hover format for a metric's values: a success rate as a percentage, others with their unit.
  function hoverValue(key) {
    if (isFraction(key)) return "%{y:.3~%}";
    const unit = unitOf(key);
    return unit ? `%{y} ${unit}` : "%{y}";
  }

  return { keyRank, byRank, orderPrefixes, headlineKeys, unitOf, isFraction, fmtValue, hoverValue };
})();
