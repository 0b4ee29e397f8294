// What the run page works out before Plotly draws: smoothing, the y-range of a constant, where marker labels
// go, and a config or summary as rows. Plain functions of plain values (no DOM, no requests), so the page
// file holds only the wiring.
"use strict";

const RunCharts = (() => {
  // TensorBoard-style debiased exponential moving average over the points in order, written as a running
  // weighted mean (m += (v - m)·(1 - w)/(1 - wⁿ)). It is the same curve as acc/(1 - wⁿ), but a constant comes
  // out as that constant exactly, where the division left floating error (200 drawn as 199.99999999999997).
  function smooth(values, weight) {
    if (!weight) return values;
    let mean = 0;
    let count = 0;
    return values.map((v) => {
      if (v === null || !Number.isFinite(v)) return v;
      count += 1;
      mean += (v - mean) * ((1 - weight) / (1 - weight ** count));
      return mean;
    });
  }

  // The value of a series ({min, max} per bucket) that never changes, or null.
  function constantValue(s) {
    let lo = Infinity;
    let hi = -Infinity;
    for (const column of [s.min, s.max]) {
      for (const v of column) {
        if (!Number.isFinite(v)) continue;
        if (v < lo) lo = v;
        if (v > hi) hi = v;
      }
    }
    return lo === hi ? lo : null;
  }

  // Plotly draws a flat line on an axis of ±1 around it, where 0.001 reads as 0: a constant gets ±10% of itself.
  function constantRange(value) {
    const pad = value === 0 ? 1 : Math.abs(value) * 0.1;
    return [value - pad, value + pad];
  }

  // Marker labels: at most this many rows at the top of a chart, each label cut to this many characters
  // (the whole text is in its hover). A label that finds no free row folds into its left neighbour as "+N".
  const LABEL_ROWS = 3;
  const LABEL_CHARS = 18;
  const LABEL_PX_PER_CHAR = 6; // 10 px system-ui, a little generous so that estimates err towards a gap
  const LABEL_ROW_PX = 16;

  function shortLabel(text) {
    return text.length > LABEL_CHARS ? `${text.slice(0, LABEL_CHARS - 1)}…` : text;
  }

  // Places labels ({x, text, …}) along the top of a plot `width` px wide whose x axis spans lo..hi: each in the
  // first row where it overlaps no other label, else folded into the label placed just before it. Returns the
  // placed labels with {text (cut), folded: [labels], row, right (anchored at its right end)}.
  function layoutLabels(labels, lo, hi, width) {
    const span = hi > lo ? hi - lo : 1;
    const rowEnds = Array(LABEL_ROWS).fill(-Infinity);
    const placed = [];
    const widthOf = (p) => (p.text.length + (p.folded.length ? ` +${p.folded.length}`.length : 0)) * LABEL_PX_PER_CHAR + 6;
    const startOf = (p) => (p.right ? p.px - widthOf(p) : p.px);
    for (const label of [...labels].sort((a, b) => a.x - b.x)) {
      const px = ((label.x - lo) / span) * width;
      const entry = { ...label, text: shortLabel(label.text), folded: [], px, row: 0, right: false };
      const w = widthOf(entry);
      entry.right = px + w > width && px - w >= 0;
      const row = rowEnds.findIndex((end) => end + 4 <= startOf(entry));
      if (row >= 0 || !placed.length) {
        entry.row = Math.max(row, 0);
        rowEnds[entry.row] = startOf(entry) + w;
        placed.push(entry);
        continue;
      }
      // The host is the rightmost label placed so far, so nothing in its row lies beyond it as it grows.
      const host = placed[placed.length - 1];
      host.folded.push(label);
      rowEnds[host.row] = startOf(host) + widthOf(host);
    }
    return placed;
  }

  function isPlainObject(value) {
    return value !== null && typeof value === "object" && !Array.isArray(value);
  }

  // A nested config or summary as [dotted path, leaf value] rows, in the order its keys were written.
  function flatten(node, prefix = "") {
    const rows = [];
    for (const [k, v] of Object.entries(node || {})) {
      const path = prefix + k;
      if (isPlainObject(v) && Object.keys(v).length) rows.push(...flatten(v, `${path}.`));
      else rows.push([path, v]);
    }
    return rows;
  }

  // A config value exactly as it was given (0.0003 stays 0.0003), never as JSON.
  function fmtExact(value) {
    if (value === null || value === undefined) return "null";
    if (Array.isArray(value)) return `[${value.map(fmtExact).join(", ")}]`;
    if (isPlainObject(value)) return Object.keys(value).length ? flatten(value).map(([k, v]) => `${k}: ${fmtExact(v)}`).join(", ") : "(empty)";
    return String(value);
  }

  // A summary value as a person reads it: numbers rounded for reading, text as written.
  function fmtPlain(value) {
    if (typeof value === "number") return Canary.fmtNumber(value);
    if (Array.isArray(value)) return `[${value.map(fmtPlain).join(", ")}]`;
    if (isPlainObject(value)) return flatten(value).map(([k, v]) => `${k}: ${fmtPlain(v)}`).join(", ");
    return value === null || value === undefined ? "—" : String(value);
  }

  return {
    smooth, constantValue, constantRange, layoutLabels, LABEL_ROW_PX, flatten, fmtExact, fmtPlain,
  };
})();
