// The segment panel: μ history per pass (each estimator and the fused value) and the hour-of-day
// profile, as Plotly charts, with links to the export of what is shown.
import { addDays, escapeHtml, localHour, localTime, milesChains, mu, plotTime } from "./format.js";
import { BANDS } from "./palette.js";
import { loadPlotly } from "./preview.js";

const API = "/api/v1";
const $ = (id) => document.getElementById(id);
const OBSERVATIONS_MAX_DAYS = 62; // the observations export spans at most 62 days
// Okabe-Ito: colour-blind safe, one colour per estimator; the fused value in black, on top.
const ESTIMATORS = [
  { key: "mu_model", label: "model-based", color: "#0072B2", symbol: "circle-open" },
  { key: "mu_direct", label: "bogie yaw (direct)", color: "#E69F00", symbol: "square-open" },
  { key: "mu_mm", label: "multiple-model", color: "#009E73", symbol: "diamond-open" },
  { key: "mu", label: "fused", color: "#000000", symbol: "circle" },
];
const MU_TICKS = [0.02, 0.03, 0.05, 0.08, 0.1, 0.15, 0.2, 0.3, 0.5];
let requestSeq = 0;

/** The period the panel shows for the current view: the view's period, or the two weeks to the day. */
function period(state) {
  if (state.view === "seasonal") return { from: state.from, to: state.to };
  return { from: addDays(state.date, -13), to: state.date };
}

function bandShapes(threshold) {
  const shapes = BANDS.slice(0, -1).map((b, k) => ({
    type: "line", xref: "paper", x0: 0, x1: 1, yref: "y", y0: [0.15, 0.1, 0.08, 0.05, 0.03][k], y1: [0.15, 0.1, 0.08, 0.05, 0.03][k],
    line: { color: "#bbb", width: 1, dash: "dot" },
  }));
  shapes.push({ type: "line", xref: "paper", x0: 0, x1: 1, yref: "y", y0: threshold, y1: threshold, line: { color: "#A50026", width: 1.5, dash: "dash" } });
  return shapes;
}

function muAxis(title) {
  return { title: { text: title, font: { size: 11 } }, type: "log", range: [Math.log10(0.012), Math.log10(0.7)], tickvals: MU_TICKS, ticktext: MU_TICKS.map(String), tickfont: { size: 10 } };
}

export function closeDrill() {
  $("drill").hidden = true;
  document.documentElement.dataset.drill = "";
}

export async function openDrill({ state, app, segmentId }) {
  const seq = ++requestSeq;
  const i = app.net.index.get(segmentId);
  const lineId = app.net.line[i], fromM = app.net.from[i], toM = app.net.to[i];
  const panel = $("drill");
  panel.hidden = false;
  document.documentElement.dataset.drill = "loading";
  $("drill-title").textContent = `${lineId} ${milesChains(fromM)} – ${milesChains(toM)}`;
  const shown = app.values.get(segmentId);
  const here = shown
    ? (state.view === "seasonal"
      ? `p10 μ ${mu(shown.mu_p10)} over the period; low on ${shown.days_low} of ${shown.days_observed} days.`
      : `This view: p10 μ ${mu(shown.mu_p10)}, ${shown.n_vehicles} vehicles, ${shown.n_passes} passes, status ${shown.status}.`)
    : "No data for this segment in the current view.";
  $("drill-summary").innerHTML = `<code>${escapeHtml(segmentId)}</code> · ${here}`;
  $("drill-close").focus({ preventScroll: true }); // keyboard: Enter or Escape closes the panel
  const { from, to } = period(state);
  const direction = state.direction || null;
  const q = new URLSearchParams({ from, to, limit: "2000" });
  if (direction) q.set("direction", direction);
  const historyUrl = `${API}/segments/${encodeURIComponent(segmentId)}/history?${q}`;
  const exportFrom = from < addDays(to, -(OBSERVATIONS_MAX_DAYS - 1)) ? addDays(to, -(OBSERVATIONS_MAX_DAYS - 1)) : from;
  const obs = new URLSearchParams({ line_id: lineId, from_m: String(fromM), to_m: String(toM), from: exportFrom, to, limit: "10000" });
  if (direction) obs.set("direction", direction);
  $("drill-export").innerHTML = `Export: per-second estimates <a href="${API}/observations?${obs}&format=csv" download>CSV</a> · `
    + `<a href="${API}/observations?${obs}&format=geojson" download>GeoJSON</a> (${exportFrom} to ${to}) · `
    + `passes <a href="${historyUrl}" download>JSON</a>`;

  let body;
  try {
    const response = await window.adhesionFetch(historyUrl);
    if (!response.ok) throw new Error(`${response.status}`);
    body = await response.json();
  } catch (error) {
    if (seq === requestSeq) $("drill-summary").textContent = `could not load the history: ${error.message}`;
    return;
  }
  await loadPlotly(); // a search can open the panel before the map's Plotly figure is up
  if (seq !== requestSeq) return;
  const zone = app.zone;
  const passes = body.passes;
  const threshold = (app.response && app.response.low_threshold) || 0.09;
  const times = passes.map((p) => plotTime(p.entered_at, zone));
  const hover = passes.map((p) => `${escapeHtml(p.vehicle_id)} · ${p.direction} · ${localTime(p.entered_at, zone)}<br>${p.n_obs} estimates, ${(p.speed_mps * 3.6).toFixed(0)} km/h`);
  const history = ESTIMATORS.map((e) => ({
    type: "scatter", mode: "markers", name: e.label, x: times, y: passes.map((p) => p[e.key]),
    text: hover, hovertemplate: `${e.label} μ %{y:.3f}<br>%{text}<extra></extra>`,
    marker: { color: e.color, symbol: e.symbol, size: e.key === "mu" ? 8 : 7, line: { width: 1.5, color: e.color } },
  }));
  const config = { displaylogo: false, responsive: true, modeBarButtonsToRemove: ["select2d", "lasso2d"] };
  await Plotly.react($("chart-history"), history, {
    height: 250, margin: { l: 44, r: 8, t: 26, b: 36 },
    title: { text: `μ per pass, ${from} to ${to} (${passes.length} passes)`, font: { size: 12 }, x: 0.02 },
    xaxis: { type: "date", tickfont: { size: 10 } }, yaxis: muAxis("μ"), shapes: bandShapes(threshold),
    legend: { orientation: "h", y: -0.22, font: { size: 10 } }, hovermode: "closest",
  }, config);

  const byHour = Array.from({ length: 24 }, () => []);
  for (const p of passes) byHour[localHour(p.entered_at, zone)].push(p.mu);
  const median = (values) => {
    const s = [...values].sort((a, b) => a - b);
    return s.length ? (s.length % 2 ? s[(s.length - 1) / 2] : (s[s.length / 2 - 1] + s[s.length / 2]) / 2) : null;
  };
  const hourMedian = byHour.map(median);
  const hourMin = byHour.map((v) => (v.length ? Math.min(...v) : null));
  const hours = [...Array(24).keys()];
  await Plotly.react($("chart-hours"), [
    { type: "bar", name: "median fused μ", x: hours, y: hourMedian, marker: { color: hourMedian.map(bandColour) },
      customdata: byHour.map((v) => v.length), hovertemplate: "%{x}:00 median μ %{y:.3f} over %{customdata} passes<extra></extra>" },
    { type: "scatter", mode: "markers", name: "lowest pass", x: hours, y: hourMin, marker: { color: "#000", symbol: "line-ew-open", size: 12, line: { width: 2 } },
      hovertemplate: "%{x}:00 lowest pass μ %{y:.3f}<extra></extra>" },
  ], {
    height: 230, margin: { l: 44, r: 8, t: 26, b: 34 },
    title: { text: `Hour of day (${zone}): low adhesion peaks at dawn`, font: { size: 12 }, x: 0.02 },
    xaxis: { dtick: 2, range: [-0.5, 23.5], title: { text: "local hour", font: { size: 10 } }, tickfont: { size: 10 } },
    yaxis: muAxis("μ"), shapes: bandShapes(threshold), showlegend: false, bargap: 0.15,
  }, config);
  document.documentElement.dataset.drill = segmentId;
}

function bandColour(value) {
  if (value === null) return "#ccc";
  const lower = [0.15, 0.1, 0.08, 0.05, 0.03, -Infinity];
  return BANDS[lower.findIndex((l) => value >= l)].color;
}
