// The operator's web map: the network drawn from the REST API (no tile server: it works offline),
// each segment coloured for the selected view, overlays, KPI strip, live vehicles and drill-down.
// Speed: all segments of one category are ONE Plotly trace, with null separators between segments.
import { addDays, escapeHtml, localTime, localToday, milesChains, mu, parseSearch } from "./format.js";
import { BANDS, GEL_SITE, MILEPOST, NO_DATA, VEHICLE, categoriesOf, shareOf } from "./palette.js";
import { openDrill, closeDrill } from "./drilldown.js";
import { drawPreview, loadPlotly } from "./preview.js";

const API = "/api/v1";
const $ = (id) => document.getElementById(id);
const BAND_LABEL = Object.fromEntries(BANDS.map((b) => [b.key, b.label]));
// Detail that would bury the colours at network scale appears as the operator zooms in (view width, °).
const MILEPOST_SPAN_DEG = 1.2;
const MILEPOST_TEXT_SPAN_DEG = 0.35;
const LINE_LABEL_SPAN_DEG = 1.6;
const MARGIN = { l: 48, r: 8, t: 8, b: 28 }; // of the Plotly figure (px), and of the first paint

const state = {
  view: "daily", date: null, hour: null, from: null, to: null, preset: null, by: "share",
  direction: "", line: "", gel: true, mileposts: true, labels: true,
};
const app = {
  zone: "Europe/London", today: null, net: null, labels: null, gel: [], vehicles: [],
  values: new Map(), response: null, highlight: null, renders: 0, plotted: false, cache: new Map(),
  span: Infinity, loadSeq: 0,
};

// --- fetching -----------------------------------------------------------------------------

async function getJson(url, { cache = false } = {}) {
  if (cache && app.cache.has(url)) return app.cache.get(url);
  const response = await window.adhesionFetch(url, { headers: { Accept: "application/json" } });
  if (!response.ok) {
    let detail = `${response.status}`;
    try { detail = (await response.json()).error || detail; } catch { /* not JSON */ }
    throw new Error(`${url.split("?")[0]}: ${detail}`);
  }
  const body = await response.json();
  if (cache) {
    if (app.cache.size > 60) app.cache.delete(app.cache.keys().next().value);
    app.cache.set(url, body);
  }
  return body;
}

function query(params) {
  const q = new URLSearchParams();
  for (const [k, v] of Object.entries(params)) if (v !== null && v !== undefined && v !== "") q.set(k, v);
  return q.toString();
}

/** The API URL the map reads for the current view: compact rows for a day, GeoJSON for a period. */
function viewUrl() {
  const direction = state.direction || null;
  if (state.view === "seasonal") return `${API}/adhesion/seasonal?${query({ from: state.from, to: state.to, direction })}`;
  const hour = state.view === "live" ? null : state.hour;
  return `${API}/map/daily?${query({ date: state.date, direction, hour })}`;
}

/** The GeoJSON export of what is shown (the "download this map" link). */
function exportUrl() {
  return viewUrl().replace(`${API}/map/daily?`, `${API}/adhesion/daily?`);
}

/** segment id → properties, from either a compact day layer or a GeoJSON collection. */
function valuesOf(body) {
  if (body.rows) {
    const cols = body.columns;
    return new Map(body.rows.map((row) => {
      const props = Object.fromEntries(cols.map((c, k) => [c, row[k]]));
      const bits = props.low_hours;
      props.low_hours = [];
      for (let h = 0; h < 24; h++) if (bits & (1 << h)) props.low_hours.push(h);
      return [props.segment_id, props];
    }));
  }
  return new Map(body.features.map((f) => [f.properties.segment_id, f.properties]));
}

// --- the network ----------------------------------------------------------------------------

function buildNetwork(layer) {
  const net = { ids: [], line: [], from: [], to: [], x: [], y: [], index: new Map(), lines: new Map() };
  for (const [segmentId, lineId, fromM, toM, geometry] of layer.segments) {
    const p = { segment_id: segmentId, line_id: lineId, from_m: fromM, to_m: toM };
    let coords = geometry.coordinates;
    if (coords.length === 2) { // a midpoint vertex: hover and click find the segment more easily
      const [[x0, y0], [x1, y1]] = coords;
      coords = [coords[0], [(x0 + x1) / 2, (y0 + y1) / 2], coords[1]];
    }
    const i = net.ids.length;
    net.ids.push(p.segment_id);
    net.line.push(p.line_id);
    net.from.push(p.from_m);
    net.to.push(p.to_m);
    net.x.push(coords.map((c) => c[0]));
    net.y.push(coords.map((c) => c[1]));
    net.index.set(p.segment_id, i);
    const line = net.lines.get(p.line_id) || { segments: [], x0: Infinity, x1: -Infinity, y0: Infinity, y1: -Infinity };
    line.segments.push(i);
    for (const [x, y] of coords) {
      line.x0 = Math.min(line.x0, x); line.x1 = Math.max(line.x1, x);
      line.y0 = Math.min(line.y0, y); line.y1 = Math.max(line.y1, y);
    }
    net.lines.set(p.line_id, line);
  }
  return net;
}

// --- classification and hover text ----------------------------------------------------------

function categoryOf(props) {
  if (!props) return NO_DATA.key;
  if (state.view === "worse") return props.status || NO_DATA.key;
  if (state.view === "seasonal" && state.by === "share") return shareOf(props.low_fraction);
  return props.band || NO_DATA.key;
}

function hoverText(i, props) {
  const net = app.net;
  const head = `<b>${net.line[i]}</b> ${milesChains(net.from[i])} – ${milesChains(net.to[i])}`;
  if (!props) return `${head}<br>No data in this view`;
  if (state.view === "seasonal") {
    const pct = Math.round(100 * props.low_fraction);
    return `${head}<br>${BAND_LABEL[props.band] || "–"} · p10 μ ${mu(props.mu_p10)} over the period`
      + `<br>low on ${props.days_low} of ${props.days_observed} days observed (${pct} %)`;
  }
  const hours = props.low_hours.length ? props.low_hours.map((h) => String(h).padStart(2, "0")).join(", ") : "none";
  const usual = props.baseline_days_observed
    ? `low ${props.baseline_days_low} of ${props.baseline_days_observed} days this time in earlier years` : "no history here yet";
  return `${head}<br>${BAND_LABEL[props.band] || "–"} · p10 μ ${mu(props.mu_p10)} · min ${mu(props.mu_min)} · median ${mu(props.mu_median)}`
    + `<br>${props.n_vehicles} vehicles · ${props.n_passes} passes · ${props.n_obs} estimates`
    + `<br>low hours: ${hours}<br>status: <b>${props.status}</b> (${usual})`;
}

// --- traces ---------------------------------------------------------------------------------

function segmentTraces() {
  const categories = [NO_DATA, ...categoriesOf(state.view, state.by)];
  const buckets = new Map(categories.map((c) => [c.key, { x: [], y: [], ids: [], text: [], count: 0 }]));
  const net = app.net;
  for (let i = 0; i < net.ids.length; i++) {
    if (state.line && net.line[i] !== state.line) continue;
    const props = app.values.get(net.ids[i]);
    const bucket = buckets.get(categoryOf(props)) || buckets.get(NO_DATA.key);
    const text = hoverText(i, props);
    const xs = net.x[i], ys = net.y[i];
    for (let k = 0; k < xs.length; k++) {
      bucket.x.push(xs[k]); bucket.y.push(ys[k]); bucket.ids.push(net.ids[i]); bucket.text.push(text);
    }
    bucket.x.push(null); bucket.y.push(null); bucket.ids.push(null); bucket.text.push(null);
    bucket.count += 1;
  }
  app.counts = Object.fromEntries([...buckets].map(([k, b]) => [k, b.count]));
  return categories.map((c) => {
    const b = buckets.get(c.key);
    return {
      type: "scatter", mode: "lines", name: c.label, x: b.x, y: b.y, customdata: b.ids, text: b.text,
      hovertemplate: "%{text}<extra></extra>", connectgaps: false,
      line: { color: c.color, width: c.width, dash: c.dash || "solid" },
      meta: { kind: "segments", category: c.key },
    };
  });
}

function highlightTrace() {
  const i = app.highlight === null ? undefined : app.net.index.get(app.highlight);
  return {
    type: "scatter", mode: "lines", x: i === undefined ? [] : app.net.x[i], y: i === undefined ? [] : app.net.y[i],
    line: { color: "rgba(0,0,0,0.45)", width: 12 }, hoverinfo: "skip", meta: { kind: "highlight" },
  };
}

function inLine(lineId) { return !state.line || lineId === state.line; }

function overlayTraces() {
  const traces = [];
  const labels = app.labels || { lines: [], places: [], mileposts: [] };
  const posts = labels.mileposts.filter((m) => inLine(m.line_id));
  traces.push({
    type: "scatter", mode: app.span < MILEPOST_TEXT_SPAN_DEG ? "markers+text" : "markers",
    visible: state.mileposts && app.span < MILEPOST_SPAN_DEG,
    x: posts.map((m) => m.lon), y: posts.map((m) => m.lat), text: posts.map((m) => String(m.miles)),
    hovertext: posts.map((m) => `Milepost ${m.line_id} ${m.miles_chains}`), hovertemplate: "%{hovertext}<extra></extra>",
    textposition: "top right", textfont: { size: 10, color: MILEPOST },
    marker: { size: 5, color: "#fff", line: { color: MILEPOST, width: 1.2 } }, meta: { kind: "mileposts" },
  });
  const lines = labels.lines.filter((l) => inLine(l.line_id));
  const places = labels.places.filter((p) => inLine(p.line_id));
  traces.push({
    type: "scatter", mode: "markers+text", visible: state.labels,
    x: places.map((p) => p.lon), y: places.map((p) => p.lat), text: places.map((p) => p.name),
    hovertemplate: "%{text}<extra></extra>", textposition: "top center", textfont: { size: 11, color: "#333" },
    marker: { size: 6, symbol: "square", color: "#333" }, meta: { kind: "places" },
  });
  traces.push({
    type: "scatter", mode: "text", visible: state.labels && app.span < LINE_LABEL_SPAN_DEG,
    x: lines.map((l) => l.lon), y: lines.map((l) => l.lat), text: lines.map((l) => l.line_id),
    hovertext: lines.map((l) => escapeHtml(l.name)), hovertemplate: "%{hovertext}<extra></extra>",
    textposition: "middle right", textfont: { size: 11, color: "#0b3c5d", family: "system-ui, sans-serif" },
    meta: { kind: "line-labels" },
  });
  if (state.view === "live") traces.push(vehicleTrace());
  return traces;
}

/** Gel sites are drawn under the segments, as open triangles: the lows they mark stay visible. */
function gelTrace() {
  const sites = app.gel.filter((s) => s.lon !== null && inLine(s.line_id));
  return {
    type: "scatter", mode: "markers", visible: state.gel,
    x: sites.map((s) => s.lon), y: sites.map((s) => s.lat),
    hovertext: sites.map((s) => `Traction-gel site ${s.id} · ${escapeHtml(s.location)}<br>${s.line_id} ${s.miles_chains}, ${s.track} · ${s.status.replaceAll("_", " ")}`),
    hovertemplate: "%{hovertext}<extra></extra>",
    marker: { size: 11, symbol: "triangle-up-open", color: GEL_SITE.color, line: { color: GEL_SITE.color, width: 1.6 } },
    meta: { kind: "gel-sites" },
  };
}

function vehicleTrace() {
  const vs = app.vehicles.filter((v) => v.lon !== null && v.lat !== null && inLine(v.line_id));
  return {
    type: "scatter", mode: "markers+text", x: vs.map((v) => v.lon), y: vs.map((v) => v.lat),
    text: vs.map((v) => v.vehicle_id), textposition: "top center", textfont: { size: 11, color: "#111" },
    customdata: vs.map(() => null),
    hovertext: vs.map((v) => `<b>${escapeHtml(v.vehicle_id)}</b> (${escapeHtml(v.fleet)}, ${escapeHtml(v.vehicle_class)})`
      + `<br>${v.online ? "online" : v.reporting ? "reporting" : "offline"} · last frame ${localTime(v.last_frame_at, app.zone, app.today)}`
      + `<br>${v.line_id || "off the map"} ${v.miles_chains || ""}`),
    hovertemplate: "%{hovertext}<extra></extra>",
    marker: {
      size: 13, symbol: vs.map((v) => (v.online || v.reporting ? "circle" : "circle-open")),
      color: vs.map((v) => (v.online || v.reporting ? VEHICLE.online : VEHICLE.offline)), line: { color: "#fff", width: 1.5 },
    },
    meta: { kind: "vehicles", vehicles: vs.map((v) => v.vehicle_id) },
  };
}

/** New positions: only the vehicles' trace is redrawn, not the 5 000 segments. */
function updateVehicles() {
  const gd = $("map");
  const index = gd.data ? gd.data.findIndex((t) => t.meta && t.meta.kind === "vehicles") : -1;
  if (index < 0) { render(); return; }
  const t = vehicleTrace();
  Plotly.restyle(gd, { x: [t.x], y: [t.y], text: [t.text], hovertext: [t.hovertext], marker: [t.marker], meta: [t.meta] }, [index]);
}

function layout() {
  const container = $("map");
  const lat0 = app.net && app.net.y.length ? app.net.y[0][0] : 52.5;
  return {
    height: container.clientHeight, margin: MARGIN,
    xaxis: { showgrid: false, zeroline: false, ticksuffix: "°", tickfont: { size: 10, color: "#777" }, constrain: "range" },
    yaxis: {
      showgrid: false, zeroline: false, ticksuffix: "°", tickfont: { size: 10, color: "#777" }, constrain: "range",
      scaleanchor: "x", scaleratio: 1 / Math.cos((lat0 * Math.PI) / 180), // equal ground distance on both axes
    },
    hovermode: "closest", hoverdistance: 12, dragmode: "pan", showlegend: false,
    plot_bgcolor: "#f4f5f2", paper_bgcolor: "#ffffff", uirevision: "network",
    hoverlabel: { bgcolor: "#fff", bordercolor: "#333", font: { size: 12, color: "#111" } },
  };
}

async function render() {
  const t0 = performance.now();
  const data = [highlightTrace(), gelTrace(), ...segmentTraces(), ...overlayTraces()];
  const t1 = performance.now();
  const container = $("map");
  const config = { responsive: true, displaylogo: false, scrollZoom: true, modeBarButtonsToRemove: ["select2d", "lasso2d"] };
  if (!app.plotted) {
    await Plotly.newPlot(container, data, layout(), config);
    app.plotted = true;
    container.on("plotly_click", (event) => {
      const point = event.points && event.points[0];
      const id = point && point.customdata;
      if (typeof id === "string") openSegment(id);
    });
    container.on("plotly_relayout", onZoom);
    const first = performance.now(); // ms since navigation started
    window.adhesionMap.firstRenderMs = first;
    document.documentElement.dataset.rendered = "true";
  } else {
    await Plotly.react(container, data, layout(), config);
  }
  app.renders += 1;
  window.adhesionMap.timings.push({ view: state.view, tracesMs: Math.round(t1 - t0), plotMs: Math.round(performance.now() - t1) });
  document.documentElement.dataset.renderedView = state.view;
  document.documentElement.dataset.renders = String(app.renders);
  renderLegend();
}

function onZoom() {
  const range = $("map")._fullLayout.xaxis.range;
  const span = Math.abs(range[1] - range[0]);
  const level = (w) => [MILEPOST_SPAN_DEG, MILEPOST_TEXT_SPAN_DEG, LINE_LABEL_SPAN_DEG].map((t) => w < t).join();
  const changed = level(span) !== level(app.span);
  app.span = span;
  if (!changed) return;
  const gd = $("map");
  const posts = gd.data.findIndex((t) => t.meta && t.meta.kind === "mileposts");
  const lines = gd.data.findIndex((t) => t.meta && t.meta.kind === "line-labels");
  if (posts >= 0) Plotly.restyle(gd, { mode: span < MILEPOST_TEXT_SPAN_DEG ? "markers+text" : "markers", visible: state.mileposts && span < MILEPOST_SPAN_DEG }, [posts]);
  if (lines >= 0) Plotly.restyle(gd, { visible: state.labels && span < LINE_LABEL_SPAN_DEG }, [lines]);
}

// --- legend, status, KPIs -------------------------------------------------------------------

function swatch(c) {
  const dash = c.dash === "dot" ? ' stroke-dasharray="2 3"' : "";
  return `<svg width="34" height="12" aria-hidden="true"><line x1="1" y1="6" x2="33" y2="6" stroke="${c.color}" stroke-width="${c.width}"${dash} stroke-linecap="round"/></svg>`;
}

function renderLegend() {
  const title = state.view === "worse" ? "Against the usual for this place and time of year"
    : state.view === "seasonal" && state.by === "share" ? "Share of observed days with low adhesion (p10 μ < 0.09)" : "Adhesion band (p10 μ)";
  const items = [...categoriesOf(state.view, state.by)].reverse().concat([NO_DATA]);
  $("legend").innerHTML = `<li class="legend-title">${title}</li>` + items.map((c) =>
    `<li data-category="${c.key}" title="${escapeHtml(c.range)}">${swatch(c)}<span>${c.label}</span><span class="range">${escapeHtml(c.short || c.range)}</span>`
    + `<span class="count">${app.counts ? app.counts[c.key] ?? 0 : ""}</span></li>`).join("")
    + `<li>${'<svg width="34" height="12" aria-hidden="true"><polygon points="17,1.5 23,10.5 11,10.5" fill="none" stroke-width="1.6" stroke="' + GEL_SITE.color + '"/></svg>'}<span>Traction-gel site</span><span class="range">treated site</span><span></span></li>`
    + (state.view === "live" ? `<li><svg width="34" height="12" aria-hidden="true"><circle cx="11" cy="6" r="5" fill="${VEHICLE.online}"/><circle cx="25" cy="6" r="4.5" fill="none" stroke="${VEHICLE.offline}" stroke-width="1.5"/></svg><span>Vehicle</span><span class="range">reporting / not</span><span></span></li>` : "");
}

function describeView() {
  const dir = state.direction ? ` · ${state.direction} mileage only` : " · both directions";
  const line = state.line ? ` · line ${state.line}` : "";
  if (state.view === "seasonal") return `Seasonal ${state.from} to ${state.to}${dir}${line}`;
  const hour = state.view !== "live" && state.hour !== null ? ` ${String(state.hour).padStart(2, "0")}:00–${String(state.hour).padStart(2, "0")}:59` : " whole day";
  const name = { daily: "Daily", worse: "Worse than usual", live: "Live" }[state.view];
  return `${name} · ${state.date}${hour}${dir}${line}`;
}

function setStatus(extra = "") {
  const observed = app.values.size;
  const shown = app.counts ? Object.values(app.counts).reduce((a, b) => a + b, 0) : 0;
  $("status").textContent = `${describeView()} — ${observed} segments observed, ${app.counts ? app.counts.nodata : 0} of ${shown} shown without data${extra}`;
}

function delta(now, before, digits = 0) {
  if (before === null || before === undefined) return "";
  const d = now - before;
  const sign = d > 0 ? "▲ +" : d < 0 ? "▼ −" : "= ";
  return `${sign}${Math.abs(d).toFixed(digits)} vs last week (${Number(before).toFixed(digits)})`;
}

function showKpis(summary) {
  app.zone = summary.timezone || app.zone;
  const set = (id, value, text) => {
    $(id).querySelector(".kpi-value").textContent = value;
    $(id).querySelector(".kpi-delta").textContent = text;
  };
  set("kpi-low", summary.segments_low.today, delta(summary.segments_low.today, summary.segments_low.last_week));
  const online = summary.vehicles_online;
  const reporting = summary.vehicles_reporting;
  $("kpi-vehicles").querySelector(".kpi-label").textContent = online === null ? "Vehicles reporting" : "Vehicles online";
  set("kpi-vehicles", online === null ? reporting.now : online, delta(online === null ? reporting.now : online, reporting.last_week));
  set("kpi-fps", summary.frames_per_s.now.toFixed(1), delta(summary.frames_per_s.now, summary.frames_per_s.last_week, 1));
  $("kpis").title = `as of ${localTime(summary.generated_at, app.zone)}; frames/s and vehicles over ${localTime(summary.window.from, app.zone)}–${localTime(summary.window.to, app.zone)}`;
}

// --- live updates (server-sent events) ------------------------------------------------------

function connectLive() {
  const source = new EventSource(window.adhesionStreamUrl(`${API}/live?interval=5`));
  source.addEventListener("summary", (e) => showKpis(JSON.parse(e.data)));
  source.addEventListener("vehicles", (e) => {
    const body = JSON.parse(e.data);
    app.vehicles = body.vehicles;
    $("live-state").textContent = `${body.live ? "live" : "no ingest in this server"} · updated ${localTime(body.generated_at, app.zone, app.today)}`;
    if (state.view === "live" && app.plotted) updateVehicles();
  });
  source.addEventListener("problem", (e) => { $("live-state").textContent = `live updates: ${JSON.parse(e.data).error}`; });
  source.onerror = () => { $("live-state").textContent = "live updates: reconnecting…"; };
  window.adhesionMap.live = source;
}

// --- views ----------------------------------------------------------------------------------

async function loadView() {
  const seq = ++app.loadSeq;
  const url = viewUrl();
  $("map-export").href = exportUrl();
  $("status").textContent = `${describeView()} — loading…`;
  let body;
  try {
    body = await getJson(url, { cache: state.view !== "live" });
  } catch (error) {
    if (seq === app.loadSeq) $("status").textContent = `could not load the view: ${error.message}`;
    return;
  }
  if (seq !== app.loadSeq) return; // a later choice superseded this one
  app.response = body;
  app.zone = body.timezone || app.zone;
  app.values = valuesOf(body);
  await render();
  setStatus();
}

function syncControls() {
  document.querySelectorAll('input[name="view"]').forEach((r) => { r.checked = r.value === state.view; });
  document.querySelectorAll("[data-views]").forEach((el) => { el.hidden = !el.dataset.views.split(" ").includes(state.view); });
  $("date").value = state.date;
  $("whole-day").checked = state.hour === null;
  $("hour").disabled = state.hour === null;
  if (state.hour !== null) $("hour").value = state.hour;
  $("hour-label").textContent = state.hour === null ? "whole day" : `${String(state.hour).padStart(2, "0")}:00–${String(state.hour).padStart(2, "0")}:59`;
  $("from").value = state.from;
  $("to").value = state.to;
  $("preset").value = state.preset || "custom";
  $("by").value = state.by;
  $("direction").value = state.direction;
  $("line").value = state.line;
  $("show-gel").checked = state.gel;
  $("show-mileposts").checked = state.mileposts;
  $("show-labels").checked = state.labels;
  const q = { view: state.view, date: state.date, hour: state.hour, from: state.view === "seasonal" ? state.from : null,
    to: state.view === "seasonal" ? state.to : null, by: state.view === "seasonal" && state.by !== "share" ? state.by : null,
    direction: state.direction, line: state.line };
  history.replaceState(null, "", `?${query(q)}`);
}

async function change(patch) {
  Object.assign(state, patch);
  syncControls();
  await loadView();
}

function seasonPresets(today) {
  const year = Number(today.slice(0, 4));
  const presets = [];
  const lastDay = (y, m) => new Date(Date.UTC(y, m, 0)).getUTCDate();
  for (const y of [year, year - 1]) {
    presets.push({ key: `winter-${y}`, label: `Winter ${y}/${String(y + 1).slice(2)}`, from: `${y}-12-01`, to: `${y + 1}-02-${lastDay(y + 1, 2)}` });
    presets.push({ key: `autumn-${y}`, label: `Autumn ${y}`, from: `${y}-09-01`, to: `${y}-11-30` });
    presets.push({ key: `summer-${y}`, label: `Summer ${y}`, from: `${y}-06-01`, to: `${y}-08-31` });
    presets.push({ key: `spring-${y}`, label: `Spring ${y}`, from: `${y}-03-01`, to: `${y}-05-31` });
  }
  const started = presets.filter((p) => p.from <= today).map((p) => ({ ...p, to: p.to > today ? today : p.to }));
  return [
    { key: "last-28", label: "Last 28 days", from: addDays(today, -27), to: today },
    { key: "last-7", label: "Last 7 days", from: addDays(today, -6), to: today },
    ...started,
  ];
}

let presets = [];

function setupControls() {
  presets = seasonPresets(app.today);
  $("preset").innerHTML = presets.map((p) => `<option value="${p.key}">${p.label}</option>`).join("") + '<option value="custom">Custom dates</option>';
  const lines = [...app.net.lines.keys()].sort();
  $("line").innerHTML = '<option value="">All lines</option>' + lines.map((l) => `<option value="${l}">${l}</option>`).join("");

  document.querySelectorAll('input[name="view"]').forEach((radio) => radio.addEventListener("change", () => {
    stopPlay();
    change({ view: radio.value });
  }));
  $("date").addEventListener("change", () => { if ($("date").value) change({ date: $("date").value }); });
  $("whole-day").addEventListener("change", () => change({ hour: $("whole-day").checked ? null : Number($("hour").value) }));
  $("hour").addEventListener("input", () => change({ hour: Number($("hour").value) }));
  $("play").addEventListener("click", () => (playing ? stopPlay() : startPlay()));
  $("preset").addEventListener("change", () => {
    const p = presets.find((x) => x.key === $("preset").value);
    if (p) change({ preset: p.key, from: p.from, to: p.to });
  });
  for (const id of ["from", "to"]) {
    $(id).addEventListener("change", () => {
      if ($("from").value && $("to").value && $("from").value <= $("to").value) change({ preset: null, from: $("from").value, to: $("to").value });
    });
  }
  $("direction").addEventListener("change", () => change({ direction: $("direction").value }));
  $("by").addEventListener("change", () => { state.by = $("by").value; syncControls(); render().then(() => setStatus()); });
  $("line").addEventListener("change", async () => {
    await change({ line: $("line").value });
    zoomTo(state.line ? app.net.lines.get(state.line) : null);
  });
  $("show-gel").addEventListener("change", () => { state.gel = $("show-gel").checked; render(); });
  $("show-mileposts").addEventListener("change", () => { state.mileposts = $("show-mileposts").checked; render(); });
  $("show-labels").addEventListener("change", () => { state.labels = $("show-labels").checked; render(); });
  $("search").addEventListener("submit", (event) => { event.preventDefault(); search($("search-text").value); });
  $("drill-close").addEventListener("click", () => { closeDrill(); app.highlight = null; render(); });
  document.addEventListener("keydown", (event) => {
    if (event.key === "Escape" && !$("drill").hidden) { closeDrill(); app.highlight = null; render(); }
  });
}

let playing = null;

function startPlay() {
  if (state.view !== "daily" && state.view !== "worse") return;
  let hour = state.hour === null || state.hour >= 23 ? 4 : state.hour;
  $("play").textContent = "■ Stop";
  $("play").setAttribute("aria-pressed", "true");
  const step = async () => {
    hour += 1;
    await change({ hour });
    if (hour >= 23) stopPlay();
  };
  playing = setInterval(() => { if (!document.hidden) step(); }, 1500);
  step();
}

function stopPlay() {
  if (playing) clearInterval(playing);
  playing = null;
  $("play").textContent = "▶ Play";
  $("play").setAttribute("aria-pressed", "false");
}

function zoomTo(box) {
  const all = [...app.net.lines.values()];
  const b = box || {
    x0: Math.min(...all.map((l) => l.x0)), x1: Math.max(...all.map((l) => l.x1)),
    y0: Math.min(...all.map((l) => l.y0)), y1: Math.max(...all.map((l) => l.y1)),
  };
  const padX = Math.max((b.x1 - b.x0) * 0.08, 0.01), padY = Math.max((b.y1 - b.y0) * 0.08, 0.006);
  Plotly.relayout($("map"), { "xaxis.range": [b.x0 - padX, b.x1 + padX], "yaxis.range": [b.y0 - padY, b.y1 + padY] });
}

function search(text) {
  $("search-error").textContent = "";
  const wanted = parseSearch(text);
  if (wanted.error) { $("search-error").textContent = wanted.error; return; }
  const line = app.net.lines.get(wanted.lineId);
  if (!line) { $("search-error").textContent = `no line ${wanted.lineId} on this network`; return; }
  const i = line.segments.find((k) => app.net.from[k] <= wanted.metres && wanted.metres < app.net.to[k])
    ?? line.segments.find((k) => Math.abs(app.net.to[k] - wanted.metres) < 1);
  if (i === undefined) { $("search-error").textContent = `${wanted.lineId} has no track at ${milesChains(wanted.metres)}`; return; }
  const xs = app.net.x[i], ys = app.net.y[i];
  const cx = xs[Math.floor(xs.length / 2)], cy = ys[Math.floor(ys.length / 2)];
  zoomTo({ x0: cx - 0.02, x1: cx + 0.02, y0: cy - 0.012, y1: cy + 0.012 });
  openSegment(app.net.ids[i]);
}

function openSegment(segmentId) {
  if (!app.net.index.has(segmentId)) return false;
  app.highlight = segmentId;
  render();
  openDrill({ state, app, segmentId });
  return true;
}

// --- start ----------------------------------------------------------------------------------

function readUrl() {
  const q = new URLSearchParams(location.search);
  if (["daily", "seasonal", "worse", "live"].includes(q.get("view"))) state.view = q.get("view");
  if (/^\d{4}-\d{2}-\d{2}$/.test(q.get("date") || "")) state.date = q.get("date");
  const hour = q.get("hour");
  if (hour !== null && /^\d{1,2}$/.test(hour) && Number(hour) <= 23) state.hour = Number(hour);
  if (/^\d{4}-\d{2}-\d{2}$/.test(q.get("from") || "") && /^\d{4}-\d{2}-\d{2}$/.test(q.get("to") || "")) {
    state.from = q.get("from"); state.to = q.get("to");
  }
  if (["increasing", "decreasing"].includes(q.get("direction"))) state.direction = q.get("direction");
  if (["share", "band"].includes(q.get("by"))) state.by = q.get("by");
  if (/^[A-Za-z0-9_.-]{1,32}$/.test(q.get("line") || "")) state.line = q.get("line");
}

/** Every segment in its colour on a canvas while plotly.js loads (preview.js). */
function paintPreview() {
  const categories = [NO_DATA, ...categoriesOf(state.view, state.by)];
  const position = new Map(categories.map((c, k) => [c.key, k]));
  const net = app.net;
  const canvas = drawPreview($("map"), net, categories, (i) => {
    if (state.line && net.line[i] !== state.line) return -1;
    return position.get(categoryOf(app.values.get(net.ids[i]))) ?? 0;
  }, MARGIN);
  $("status").textContent = "loading the interactive map (hover, zoom, click)…";
  return canvas;
}

/** Resolves once the browser has put a frame with the canvas on screen (the next frame has begun). */
function painted() {
  return new Promise((resolve) => requestAnimationFrame(() => requestAnimationFrame(() => {
    window.adhesionMap.firstPaintMs = performance.now(); // ms since navigation started
    document.documentElement.dataset.firstPaint = "true";
    resolve();
  })));
}

async function start() {
  // startedMs: when this module starts; plotly.js is loaded only after the first paint.
  window.adhesionMap = { state, app, openSegment, search, startedMs: performance.now(), firstPaintMs: null, firstRenderMs: null, timings: [] };
  readUrl();
  // The day comes from the server's operator time zone (the summary says which day is today).
  // The first requests were started by prefetch.js, before plotly.js was parsed.
  const early = window.adhesionPrefetch || {};
  const summaryPromise = (early.summary || getJson(`${API}/summary`)).catch(() => null);
  const networkPromise = early.network || getJson(`${API}/map/network`);
  const extrasPromise = Promise.all([
    getJson(`${API}/network/labels?milepost_every_miles=1`).catch(() => null),
    getJson(`${API}/network/gel-sites`).catch(() => ({ sites: [] })),
  ]);
  const summary = await summaryPromise;
  if (summary) { app.zone = summary.timezone; app.today = summary.date; showKpis(summary); } else { app.today = localToday(app.zone); }
  $("zone").textContent = app.zone;
  state.date = state.date || app.today;
  const autumn = seasonPresets(app.today).find((p) => p.key.startsWith("autumn"));
  if (!state.from) Object.assign(state, { preset: autumn.key, from: autumn.from, to: autumn.to });
  else state.preset = seasonPresets(app.today).find((p) => p.from === state.from && p.to === state.to)?.key || null;
  const first = early.first && early.first.ready ? await early.first.ready.catch(() => null) : early.first;
  const viewPromise = (first && first.url === viewUrl() ? first.body : getJson(viewUrl())).catch((error) => error);
  try {
    const layer = await networkPromise;
    const t = performance.now();
    app.net = buildNetwork(layer);
    window.adhesionMap.timings.push({ networkReadyAt: Math.round(t), buildMs: Math.round(performance.now() - t) });
  } catch (error) {
    $("status").textContent = `could not load the network: ${error.message}`;
    return;
  }
  const [labels, gel] = await extrasPromise;
  app.labels = labels;
  app.gel = gel.sites;
  setupControls();
  syncControls();
  const body = await viewPromise;
  if (body instanceof Error) {
    $("status").textContent = `could not load the view: ${body.message}`;
  } else {
    app.response = body;
    app.values = valuesOf(body);
    if (state.view !== "live") app.cache.set(viewUrl(), body);
  }
  $("map-export").href = exportUrl();
  const preview = paintPreview();
  await painted(); // on screen before plotly.js holds the main thread for a second or more
  try {
    await loadPlotly();
  } catch (error) {
    $("status").textContent = error.message;
    return;
  }
  await render();
  preview.remove(); // the Plotly figure (hover, zoom, click) is drawn over the same place
  setStatus();
  if (state.line) zoomTo(app.net.lines.get(state.line));
  connectLive();
}

start();
