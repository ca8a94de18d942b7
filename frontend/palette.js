// Colours of the map. Bands and statuses use Paul Tol's "sunset" scheme: colour-blind safe and
// ordered in lightness, dark blue (best) → light → dark red (worst), so the order reads in grey too.
// "No data" is a thin dotted mid grey: distinct from every band by line style as well as colour,
// and never drawn like good rail.

export const BANDS = [
  { key: "excellent", label: "Excellent", range: "μ ≥ 0.15", color: "#364B9A", width: 3 },
  { key: "good", label: "Good", range: "0.10 ≤ μ < 0.15", short: "0.10–0.15", color: "#6EA6CD", width: 3 },
  { key: "moderate", label: "Moderate", range: "0.08 ≤ μ < 0.10", short: "0.08–0.10", color: "#FDB366", width: 3.5 },
  { key: "poor", label: "Poor", range: "0.05 ≤ μ < 0.08", short: "0.05–0.08", color: "#F67E4B", width: 4 },
  { key: "very_poor", label: "Very poor", range: "0.03 ≤ μ < 0.05", short: "0.03–0.05", color: "#DD3D2D", width: 4.5 },
  { key: "extreme", label: "Extreme", range: "μ < 0.03", color: "#A50026", width: 5 },
];

export const STATUSES = [
  { key: "good", label: "Good", range: "p10 μ at or above the low threshold", short: "not low", color: "#4A7BB7", width: 3 },
  { key: "expected", label: "Expected", range: "low, as usual here at this time of year", short: "low, as usual", color: "#FDB366", width: 4 },
  { key: "reportable", label: "Reportable", range: "low, worse than usual here", short: "low, unusual", color: "#A50026", width: 5 },
];

// Seasonal view, "where is it usually low": the share of observed days whose p10 μ was low.
export const LOW_SHARES = [
  { key: "never", label: "Never low", range: "low on no day observed", short: "0 % of days", color: "#364B9A", width: 3, min: 0 },
  { key: "rarely", label: "Rarely", range: "low on under 10 % of days", short: "< 10 %", color: "#6EA6CD", width: 3, min: 1e-9 },
  { key: "sometimes", label: "Sometimes", range: "low on 10–25 % of days", short: "10–25 %", color: "#FDB366", width: 3.5, min: 0.1 },
  { key: "often", label: "Often", range: "low on 25–50 % of days", short: "25–50 %", color: "#F67E4B", width: 4, min: 0.25 },
  { key: "usually", label: "Usually", range: "low on half the days or more", short: "≥ 50 %", color: "#A50026", width: 5, min: 0.5 },
];

export const NO_DATA = { key: "nodata", label: "No data", range: "not observed in this view", short: "not observed", color: "#8C8C8C", width: 1.5, dash: "dot" };

export const GEL_SITE = { color: "#117733", line: "#FFFFFF" };
export const VEHICLE = { online: "#222222", offline: "#777777" };
export const MILEPOST = "#6B6B6B";

/** The legend categories of a view, worst drawn last (on top). */
export function categoriesOf(view, seasonalBy = "share") {
  if (view === "worse") return STATUSES;
  if (view === "seasonal" && seasonalBy === "share") return LOW_SHARES;
  return BANDS;
}

/** The low-share category of a fraction of days (0…1). */
export function shareOf(fraction) {
  let key = LOW_SHARES[0].key;
  for (const c of LOW_SHARES) if (fraction >= c.min) key = c.key;
  return key;
}
