// Every chart of the job page, drawn with Plotly.js (vendored by `make setup`, loaded once on first use).

const VENDOR_URL = "/ui/vendor/plotly.min.js";
// A load the network cut (a dropped connection mid-download) is tried again after each of these waits; a load the
// server refused (404: `make setup` has not installed it) is said at once, with the server's message.
const RETRY_WAITS_MS = [500, 1000, 2000, 4000, 8000];

let loading = null;

function inject() {
  return new Promise((resolve, reject) => {
    const script = document.createElement("script");
    script.src = VENDOR_URL;
    script.onload = () => (window.Plotly ? resolve(window.Plotly)
      : reject(new Error("plotly.min.js loaded but defined no Plotly")));
    script.onerror = () => { script.remove(); reject(new Error("the script did not load")); };
    document.head.append(script);
  });
}

/** Why the script did not load: the server's refusal as an Error, or null when the request itself failed. */
async function refusal() {
  let resp;
  try {
    resp = await fetch(VENDOR_URL, { cache: "no-store" });
  } catch {
    return null;
  }
  if (resp.ok) return null;  // it is there: the script's own load was cut
  const body = await resp.json().catch(() => ({}));
  return new Error(resp.status === 404 ? `Plotly.js is not installed: ${body.message || "run `make setup`"}`
    : `Plotly.js did not load: HTTP ${resp.status} ${body.message || ""}`.trim());
}

async function load() {
  for (let attempt = 0; ; attempt += 1) {
    try {
      return await inject();
    } catch (err) {
      const refused = await refusal();
      if (refused) throw refused;
      if (attempt >= RETRY_WAITS_MS.length) {
        throw new Error(`Plotly.js did not load after ${attempt + 1} tries: ${err.message}`);
      }
      await new Promise((r) => setTimeout(r, RETRY_WAITS_MS[attempt]));
    }
  }
}

export function plotly() {
  if (window.Plotly) return Promise.resolve(window.Plotly);
  if (!loading) loading = load().catch((err) => { loading = null; throw err; });
  return loading;
}

const PALETTE = ["#2f6fe4", "#e4572e", "#17a673", "#a05eb5", "#d99a00", "#1aa3c2", "#c2185b", "#6d8b2b"];
export const STAGE_COLORS = {
  hands: "#7a8ca3", keyframes: "#9fb1c6", abstract: "#5c6f89", observe: "#1aa3c2", plan: "#a05eb5",
  imagine: "#2f6fe4", track: "#5a9bf0", depth: "#8fb8f5", grasp: "#d99a00", trajectory: "#e4572e",
  execute: "#17a673", verify: "#6d8b2b",
};
export const attemptColor = (k) => PALETTE[k % PALETTE.length];

function theme() {
  const css = getComputedStyle(document.documentElement);
  const v = (name) => css.getPropertyValue(name).trim();
  return { fg: v("--fg"), muted: v("--muted"), grid: v("--border"), bg: v("--panel") };
}

function axisStyle(extra = {}) {
  const t = theme();
  return { gridcolor: t.grid, zerolinecolor: t.grid, linecolor: t.grid, color: t.muted, ...extra };
}

function layoutOf(extra) {
  const t = theme();
  return {
    paper_bgcolor: "rgba(0,0,0,0)", plot_bgcolor: "rgba(0,0,0,0)", font: { color: t.fg, size: 12 },
    margin: { l: 56, r: 16, t: 10, b: 42 }, xaxis: axisStyle(), yaxis: axisStyle(),
    legend: { orientation: "h", y: -0.22, font: { color: t.muted } }, ...extra,
  };
}

const CONFIG = { displaylogo: false, responsive: true, modeBarButtonsToRemove: ["lasso2d", "select2d"] };

/** The windowed wrist speed per demo frame, ε, and the keyframes chosen (paper: mean speed over W_t < ε). */
export async function speedPlot(el, kf, onPick) {
  const P = await plotly();
  if (!el.isConnected) return;
  const t = theme();
  const x = kf.speed_px_per_frame.map((_, i) => i);
  const y = kf.speed_px_per_frame.map((s) => (s < 0 ? null : s));  // -1: no hand in that frame
  const traces = [
    { x, y, type: "scatter", mode: "lines", name: "wrist speed", line: { color: PALETTE[0], width: 2 },
      hovertemplate: "frame %{x}<br>%{y:.2f} px/frame<extra></extra>" },
    { x: [0, x.length - 1], y: [kf.epsilon_px, kf.epsilon_px], type: "scatter", mode: "lines",
      name: `ε = ${kf.epsilon_px.toFixed(2)} px/frame`, line: { color: PALETTE[1], dash: "dash", width: 1.5 },
      hoverinfo: "skip" },
    { x: kf.indices, y: kf.indices.map((i) => (kf.speed_px_per_frame[i] < 0 ? 0 : kf.speed_px_per_frame[i])),
      type: "scatter", mode: "markers", name: `keyframes (${kf.indices.length})`,
      marker: { color: PALETTE[2], size: 10, symbol: "diamond", line: { color: t.bg, width: 1 } },
      hovertemplate: "keyframe %{x}<extra></extra>" },
  ];
  const layout = layoutOf({ height: 260, margin: { l: 56, r: 16, t: 34, b: 44 },
    legend: { orientation: "h", x: 0, y: 1.02, yanchor: "bottom", font: { color: t.muted } },
    xaxis: axisStyle({ title: { text: "demo frame" } }),
    yaxis: axisStyle({ title: { text: "px / frame" }, rangemode: "tozero" }),
    shapes: kf.indices.map((i) => ({ type: "line", x0: i, x1: i, yref: "paper", y0: 0, y1: 1,
      line: { color: PALETTE[2], width: 1, dash: "dot" } })) });
  await P.react(el, traces, layout, CONFIG);
  if (onPick) el.on("plotly_click", (ev) => onPick(ev.points[0].x));
}

/** Seconds per stage, one bar per phase (the demo, each observation and plan, each attempt), stacked by stage. */
export async function timingPlot(el, rows) {
  const P = await plotly();
  if (!el.isConnected) return;
  const groups = [...new Set(rows.map((r) => r.group))];
  const stages = [...new Set(rows.map((r) => r.stage))];
  const traces = stages.map((stage) => ({
    type: "bar", orientation: "h", name: stage, marker: { color: STAGE_COLORS[stage] || "#888" },
    y: groups, x: groups.map((g) => rows.filter((r) => r.group === g && r.stage === stage)
      .reduce((sum, r) => sum + r.seconds, 0) || null),
    hovertemplate: `%{y} · ${stage}: %{x:.2f} s<extra></extra>`,
  }));
  const layout = layoutOf({ barmode: "stack", height: Math.max(340, 70 + 26 * groups.length),
    margin: { l: 110, r: 16, t: 6, b: 40 },
    xaxis: axisStyle({ title: { text: "seconds" } }),
    yaxis: axisStyle({ autorange: "reversed", type: "category" }),
    legend: { orientation: "v", x: 1.02, y: 1, traceorder: "normal", font: { color: theme().muted } } });
  await P.react(el, traces, layout, CONFIG);
}

const xyz = (points) => ({
  x: points.map((p) => (p ? p[0] : null)), y: points.map((p) => (p ? p[1] : null)), z: points.map((p) => (p ? p[2] : null)),
});

/** The scene's point cloud (base frame, m) with every attempt's raw and refined object path and its chosen grasp. */
export async function pathPlot3d(el, cloud, attempts) {
  const P = await plotly();
  if (!el.isConnected) return;
  const traces = [];
  if (cloud) {
    traces.push({ type: "scatter3d", mode: "markers", name: "point cloud", x: cloud.x, y: cloud.y, z: cloud.z,
      marker: { size: 1.6, color: cloud.rgb, opacity: 0.9 }, hoverinfo: "skip", meta: { kind: "cloud" } });
  }
  attempts.forEach((a, k) => {
    if (!a.paths) return;
    const color = attemptColor(k);
    traces.push({ type: "scatter3d", mode: "lines+markers", name: `${a.key} raw`, ...xyz(a.paths.raw),
      line: { color, width: 3, dash: "dash" }, marker: { size: 2.5, color }, meta: { attempt: a.key, kind: "raw" },
      hovertemplate: `${a.key} raw<br>%{x:.3f}, %{y:.3f}, %{z:.3f} m<extra></extra>` });
    traces.push({ type: "scatter3d", mode: "lines", name: `${a.key} refined`, ...xyz(a.paths.refined),
      line: { color, width: 7 }, meta: { attempt: a.key, kind: "refined" },
      hovertemplate: `${a.key} refined<br>%{x:.3f}, %{y:.3f}, %{z:.3f} m<extra></extra>` });
    const g = a.grasps && a.grasps.chosen !== null ? a.grasps.candidates[a.grasps.chosen] : null;
    if (g) {
      traces.push({ type: "scatter3d", mode: "markers", name: `${a.key} grasp`, x: [g.position[0]], y: [g.position[1]],
        z: [g.position[2]], marker: { size: 6, color, symbol: "diamond" }, meta: { attempt: a.key, kind: "grasp" },
        hovertemplate: `${a.key} grasp, quality %{customdata:.2f}<extra></extra>`, customdata: [g.quality] });
    }
  });
  const t = theme();
  const axis = (title) => ({ title: { text: title }, gridcolor: t.grid, zerolinecolor: t.grid, color: t.muted,
    backgroundcolor: "rgba(0,0,0,0)", showbackground: false });
  const layout = layoutOf({ height: 520, margin: { l: 0, r: 0, t: 0, b: 0 }, uirevision: "keep",
    scene: { aspectmode: "data", xaxis: axis("x (m)"), yaxis: axis("y (m)"), zaxis: axis("z (m)"),
      camera: { eye: { x: -1.3, y: -1.3, z: 1.0 } } },
    legend: { orientation: "v", x: 0, y: 1, font: { color: t.muted } } });
  await P.react(el, traces, layout, CONFIG);
}

/** The raw and refined paths and the gripper's waypoints projected onto the observation the attempt started from. */
export async function projectedPlot(el, imageUrl, projected) {
  const P = await plotly();
  if (!el.isConnected) return;
  const { width, height } = projected;
  const series = [["raw", "raw (lifted from imagination)", { dash: "dash", width: 2 }, PALETTE[1]],
    ["refined", "refined", { width: 3 }, PALETTE[0]], ["gripper", "gripper waypoints", { width: 1 }, PALETTE[2]]];
  const traces = series.filter(([k]) => projected[k] && projected[k].length).map(([k, name, line, color]) => ({
    type: "scatter", mode: k === "gripper" ? "markers" : "lines+markers", name,
    x: projected[k].map((p) => (p ? p[0] : null)), y: projected[k].map((p) => (p ? p[1] : null)),
    line: { ...line, color }, marker: { size: k === "gripper" ? 6 : 4, color },
    hovertemplate: `${k}: (%{x:.0f}, %{y:.0f}) px<extra></extra>`,
  }));
  const layout = layoutOf({ height: 360, margin: { l: 40, r: 10, t: 6, b: 30 },
    xaxis: axisStyle({ range: [0, width], showgrid: false, constrain: "domain" }),
    yaxis: axisStyle({ range: [height, 0], showgrid: false, scaleanchor: "x", constrain: "domain" }),
    images: [{ source: imageUrl, xref: "x", yref: "y", x: 0, y: 0, sizex: width, sizey: height, sizing: "stretch",
      layer: "below" }],
    legend: { orientation: "h", y: -0.12, font: { color: theme().muted } } });
  await P.react(el, traces, layout, CONFIG);
}

export function purge(el) {
  if (window.Plotly && el) window.Plotly.purge(el);
}
