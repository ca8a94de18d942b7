// The first paint of the map, before plotly.js is ready: every segment in its view's colour on a
// plain canvas. plotly.js takes 1.4–1.8 s to evaluate on the project's machine (4.7 MB), longer
// than the whole budget of a first render, so the controller sees the map at once and gets hover,
// zoom and click when the Plotly figure replaces this canvas (same projection, same colours).

const PAD_FRACTION = 0.06;
const PLOT_BACKGROUND = "#f4f5f2"; // the Plotly layout's plot_bgcolor

/**
 * Draws ``net`` (buildNetwork) on a canvas over ``container``; returns the canvas.
 * ``styles``: line styles in drawing order (worst last, on top); ``styleOf(i)``: segment i's
 * index in ``styles``, or -1 to leave it out (another line is selected).
 */
export function drawPreview(container, net, styles, styleOf, margin) {
  const canvas = document.createElement("canvas");
  canvas.className = "map-preview";
  canvas.setAttribute("aria-hidden", "true");
  const width = container.clientWidth, height = container.clientHeight;
  const ratio = window.devicePixelRatio || 1;
  canvas.width = Math.round(width * ratio);
  canvas.height = Math.round(height * ratio);
  canvas.style.width = `${width}px`;
  canvas.style.height = `${height}px`;
  container.parentNode.insertBefore(canvas, container.nextSibling);
  const box = bounds(net);
  if (!box) return canvas;
  // Equal ground distance on both axes, as the Plotly layout (scaleratio 1 / cos(latitude)).
  const stretch = 1 / Math.cos((box.lat0 * Math.PI) / 180);
  const plotW = width - margin.l - margin.r, plotH = height - margin.t - margin.b;
  // Plotly's autorange also fits the place and milepost markers: about this much more room.
  const pad = 1 + 2 * PAD_FRACTION;
  const scale = Math.min(plotW / ((box.x1 - box.x0) * pad || 1), plotH / ((box.y1 - box.y0) * stretch * pad || 1));
  const cx = (box.x0 + box.x1) / 2, cy = (box.y0 + box.y1) / 2;
  const px = (x) => margin.l + plotW / 2 + (x - cx) * scale;
  const py = (y) => margin.t + plotH / 2 - (y - cy) * scale * stretch;
  const ctx = canvas.getContext("2d");
  ctx.scale(ratio, ratio);
  ctx.fillStyle = PLOT_BACKGROUND;
  ctx.fillRect(margin.l, margin.t, plotW, plotH);
  ctx.lineCap = "round";
  // One path per style, in the order of the Plotly traces.
  const groups = styles.map(() => []);
  for (let i = 0; i < net.ids.length; i++) {
    const k = styleOf(i);
    if (k >= 0) groups[k].push(i);
  }
  styles.forEach((style, k) => {
    const members = groups[k];
    ctx.strokeStyle = style.color;
    ctx.lineWidth = style.width;
    ctx.setLineDash(style.dash ? [2, 3] : []);
    ctx.beginPath();
    for (const i of members) {
      const xs = net.x[i], ys = net.y[i];
      ctx.moveTo(px(xs[0]), py(ys[0]));
      for (let k = 1; k < xs.length; k++) ctx.lineTo(px(xs[k]), py(ys[k]));
    }
    ctx.stroke();
  });
  return canvas;
}

function bounds(net) {
  let x0 = Infinity, x1 = -Infinity, y0 = Infinity, y1 = -Infinity;
  for (let i = 0; i < net.ids.length; i++) {
    for (const x of net.x[i]) { if (x < x0) x0 = x; if (x > x1) x1 = x; }
    for (const y of net.y[i]) { if (y < y0) y0 = y; if (y > y1) y1 = y; }
  }
  if (!Number.isFinite(x0)) return null;
  return { x0, x1, y0, y1, lat0: net.y[0][0] };
}

/** plotly.js, loaded once the first paint is on screen (a promise of the Plotly global). */
export function loadPlotly(src = "/static/plotly.min.js") {
  if (window.Plotly) return Promise.resolve(window.Plotly);
  if (!window.adhesionPlotly) {
    window.adhesionPlotly = new Promise((resolve, reject) => {
      const script = document.createElement("script");
      script.src = src;
      script.onload = () => resolve(window.Plotly);
      script.onerror = () => reject(new Error(`${src}: could not be loaded`));
      document.head.appendChild(script);
    });
  }
  return window.adhesionPlotly;
}
