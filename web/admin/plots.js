// The results page's plots, drawn in the browser from the results API's data:
//   boxPlot(measure)          one objective measure per condition (GET .../results/boxplots:
//                             the box statistics come computed from server/analysis/plots.py)
//   pathsFigure(layout, ...)  every analysed trial's path of one condition on the hall map
//                             (GET .../results/paths), drawn with the replay's TopDown
//   powerPlot(power)          each measure's Friedman power against the study size
//                             (GET .../results/power: computed in server/analysis/power.py)
// SVG and canvas in plain JavaScript: no server-side rendering on a busy study server, and
// the numbers stay readable (each box has a text summary for screen readers).

import { h, num } from "./api.js";
import { TopDown } from "./replay.js";

const SVG = "http://www.w3.org/2000/svg";

function s(tag, attrs = {}, ...children) {
  const el = document.createElementNS(SVG, tag);
  for (const [k, v] of Object.entries(attrs)) if (v !== null && v !== undefined) el.setAttribute(k, String(v));
  for (const c of children.flat()) if (c !== null && c !== undefined) el.append(c instanceof Node ? c : document.createTextNode(String(c)));
  return el;
}

/** Round tick values covering [lo, hi]. */
function ticks(lo, hi, count = 4) {
  if (!(hi > lo)) return [lo];
  const raw = (hi - lo) / count;
  const mag = 10 ** Math.floor(Math.log10(raw));
  const step = [1, 2, 2.5, 5, 10].map((f) => f * mag).find((v) => v >= raw) || raw;
  const out = [];
  for (let v = Math.ceil(lo / step) * step; v <= hi + 1e-9; v += step) out.push(Number(v.toFixed(10)));
  return out;
}

/** One box plot: a box per condition (quartiles, median, Tukey whiskers, outliers) over the
 * per-participant values (dots). */
export function boxPlot(m) {
  const W = 380;
  const H = 230;
  const pad = { l: 48, r: 10, t: 8, b: 30 };
  const all = m.boxes.flatMap((b) => b.values);
  let lo = Math.min(...all);
  let hi = Math.max(...all);
  if (lo === hi) {
    lo -= 0.5 * Math.abs(lo || 1);
    hi += 0.5 * Math.abs(hi || 1);
  }
  const span = hi - lo;
  lo -= 0.05 * span;
  hi += 0.05 * span;
  const y = (v) => pad.t + (H - pad.t - pad.b) * (1 - (v - lo) / (hi - lo));
  const band = (W - pad.l - pad.r) / Math.max(1, m.boxes.length);
  const cx = (i) => pad.l + band * (i + 0.5);
  const title = `${m.label}${m.unit ? ` (${m.unit})` : ""}`;
  const svg = s("svg", {
    viewBox: `0 0 ${W} ${H}`,
    class: "boxplot",
    role: "img",
    "aria-label": `Box plot of ${title} per condition`,
    "data-measure": m.measure,
  });
  for (const t of ticks(lo, hi)) {
    svg.append(
      s("line", { x1: pad.l, x2: W - pad.r, y1: y(t), y2: y(t), class: "grid" }),
      s("text", { x: pad.l - 5, y: y(t) + 4, class: "tick", "text-anchor": "end" }, num(t, Math.abs(t) < 10 && t % 1 ? 2 : 0)),
    );
  }
  m.boxes.forEach((b, i) => {
    const x = cx(i);
    const w = Math.min(34, band * 0.55);
    const g = s("g", { class: "box", "data-condition": b.condition });
    g.append(s("title", {}, `${b.condition}: n ${b.n}, median ${num(b.median, 2)}, quartiles ${num(b.q1, 2)}–${num(b.q3, 2)}`));
    if (b.n) {
      g.append(
        s("line", { x1: x, x2: x, y1: y(b.whisker_low), y2: y(b.q1), class: "whisker" }),
        s("line", { x1: x, x2: x, y1: y(b.q3), y2: y(b.whisker_high), class: "whisker" }),
        s("line", { x1: x - w / 4, x2: x + w / 4, y1: y(b.whisker_low), y2: y(b.whisker_low), class: "whisker" }),
        s("line", { x1: x - w / 4, x2: x + w / 4, y1: y(b.whisker_high), y2: y(b.whisker_high), class: "whisker" }),
        s("rect", { x: x - w / 2, y: y(b.q3), width: w, height: Math.max(1, y(b.q1) - y(b.q3)), class: "iqr" }),
        s("line", { x1: x - w / 2, x2: x + w / 2, y1: y(b.median), y2: y(b.median), class: "median" }),
      );
      b.values.forEach((v, k) => {
        const jitter = b.values.length > 1 ? ((k / (b.values.length - 1)) - 0.5) * w * 0.6 : 0;
        g.append(s("circle", { cx: x + jitter, cy: y(v), r: 2.4, class: "dot" }));
      });
      for (const o of b.outliers) g.append(s("circle", { cx: x, cy: y(o), r: 3.6, class: "outlier" }));
    }
    g.append(s("text", { x, y: H - pad.b + 16, class: "label", "text-anchor": "middle" }, b.condition));
    svg.append(g);
  });
  svg.append(s("line", { x1: pad.l, x2: pad.l, y1: pad.t, y2: H - pad.b, class: "axis" }));
  return h(
    "figure",
    { class: "plot" },
    h("figcaption", {}, title, m.lower_is_better ? h("span", { class: "dir" }, " · lower is better") : null),
    svg,
  );
}

const PATH_COLOURS = ["#1b5fbf", "#c2410c", "#15803d", "#7e22ce", "#b91c1c", "#0e7490", "#a16207", "#be185d"];

/** Every path of one condition on the hall map: one canvas, a colour per participant. */
export function pathsFigure(layout, condition, paths, participants) {
  const width = 460;
  const canvas = h("canvas", {
    width,
    height: Math.round(((width - 24) * layout.size_m[1]) / layout.size_m[0]) + 24,
    class: "paths",
    role: "img",
    "data-condition": condition,
    "data-paths": paths.length,
    "aria-label": `${paths.length} recorded paths of condition ${condition} in ${layout.name}`,
  });
  const view = new TopDown(canvas, layout);
  view.drawLayout();
  const c = view.ctx;
  c.lineWidth = 1.6;
  c.globalAlpha = 0.7;
  for (const p of paths) {
    c.strokeStyle = PATH_COLOURS[participants.indexOf(p.participant) % PATH_COLOURS.length];
    c.beginPath();
    p.x_m.forEach((x, i) => {
      const [px, py] = view.px(x, p.y_m[i]);
      if (i === 0) c.moveTo(px, py);
      else c.lineTo(px, py);
    });
    c.stroke();
  }
  c.globalAlpha = 1;
  return h("figure", { class: "plot paths-plot" }, h("figcaption", {}, `${condition} · ${paths.length} trial${paths.length === 1 ? "" : "s"}`), canvas);
}

/** The colour key of the participants drawn in `pathsFigure`. */
export function participantKey(participants) {
  return h(
    "p",
    { class: "legend" },
    participants.map((code, i) => {
      const key = h("span", { class: "key line" });
      key.style.background = PATH_COLOURS[i % PATH_COLOURS.length]; // CSSOM: the CSP allows it
      return [key, ` ${code}  `];
    }),
  );
}

/** The study size at which a power curve first reaches `target`, or null. */
export function sizeFor(sizes, power, target = 0.8) {
  const i = power.findIndex((p) => p >= target);
  return i < 0 ? null : sizes[i];
}

/** Power curves: per measure, the share of bootstrap studies of each size whose Friedman test
 * has p < alpha; the dashed line is 0.8, the usual target. One line per measure, with a key
 * that says where each reaches 0.8. */
export function powerPlot(p, target = 0.8) {
  const W = 560;
  const H = 260;
  const pad = { l: 44, r: 14, t: 10, b: 34 };
  const lo = Math.min(...p.sizes);
  const hi = Math.max(...p.sizes);
  const x = (n) => pad.l + (W - pad.l - pad.r) * (hi > lo ? (n - lo) / (hi - lo) : 0.5);
  const y = (v) => pad.t + (H - pad.t - pad.b) * (1 - v);
  const svg = s("svg", {
    viewBox: `0 0 ${W} ${H}`,
    class: "boxplot power",
    role: "img",
    "aria-label": `Power of the Friedman test against the number of participants, ${p.measures.length} measures`,
  });
  for (const t of [0, 0.2, 0.4, 0.6, 0.8, 1]) {
    svg.append(
      s("line", { x1: pad.l, x2: W - pad.r, y1: y(t), y2: y(t), class: t === target ? "target" : "grid" }),
      s("text", { x: pad.l - 5, y: y(t) + 4, class: "tick", "text-anchor": "end" }, num(t, 1)),
    );
  }
  for (const n of p.sizes) {
    svg.append(s("text", { x: x(n), y: H - pad.b + 15, class: "tick", "text-anchor": "middle" }, n));
  }
  svg.append(
    s("text", { x: pad.l + (W - pad.l - pad.r) / 2, y: H - 4, class: "label", "text-anchor": "middle" }, "participants"),
    s("line", { x1: pad.l, x2: pad.l, y1: pad.t, y2: H - pad.b, class: "axis" }),
  );
  const key = [];
  p.measures.forEach((m, i) => {
    const colour = PATH_COLOURS[i % PATH_COLOURS.length];
    const points = p.sizes.map((n, k) => `${x(n).toFixed(1)},${y(m.power[k]).toFixed(1)}`).join(" ");
    const g = s("g", { class: "curve", "data-measure": m.measure });
    g.append(
      s("title", {}, `${m.label}: ${p.sizes.map((n, k) => `n ${n}: ${num(m.power[k], 2)}`).join(", ")}`),
      s("polyline", { points, fill: "none", stroke: colour, "stroke-width": 2 }),
      ...p.sizes.map((n, k) => s("circle", { cx: x(n), cy: y(m.power[k]), r: 2.6, fill: colour })),
    );
    svg.append(g);
    const swatch = h("span", { class: "key line" });
    swatch.style.background = colour; // CSSOM: the CSP allows it
    const at = sizeFor(p.sizes, m.power, target);
    key.push(
      h(
        "li",
        { "data-measure": m.measure },
        swatch,
        ` ${m.label}: `,
        at === null ? `below ${target} up to n = ${hi}` : `${target} from n = ${at}`,
        h("span", { class: "dir" }, ` (from ${m.participants} participant${m.participants === 1 ? "" : "s"})`),
      ),
    );
  });
  return h(
    "figure",
    { class: "plot power-plot" },
    h("figcaption", {}, `Power of the Friedman test (p < ${p.alpha}) by study size`),
    svg,
    h("ul", { class: "legend power-key" }, key),
  );
}
