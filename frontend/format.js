// Formatting shared by the map and the drill-down: miles and chains, local times, μ.
// Chainage is in metres throughout the API; the railway reads it as miles and chains.

export const METRES_PER_MILE = 1609.344;
export const CHAINS_PER_MILE = 80;
const METRES_PER_CHAIN = METRES_PER_MILE / CHAINS_PER_MILE; // 20.1168 m

/** Metres → "6m 52ch" (nearest chain), as backend/network/chainage.py formats it. */
export function milesChains(metres) {
  if (metres === null || metres === undefined || !Number.isFinite(metres) || metres < 0) return "–";
  const totalChains = metres / METRES_PER_CHAIN;
  let miles = Math.floor(totalChains / CHAINS_PER_MILE);
  let chains = Math.round(totalChains - miles * CHAINS_PER_MILE);
  if (chains === CHAINS_PER_MILE) { miles += 1; chains = 0; }
  return `${miles}m ${String(chains).padStart(2, "0")}ch`;
}

const MILES_CHAINS = /^\s*(\d+)\s*(?:(?:miles?|mi|m)\s*[ .]?|[ .])\s*(\d{1,2})\s*(?:chains?|ch|c)?\s*$/i;
const MILES_ONLY = /^\s*(\d+)\s*(?:miles?|mi|m)?\s*$/i;

/** "6m 52ch", "6 52", "6.52" (miles.chains, not a decimal) or "6m" → metres; null if not one. */
export function parseMilesChains(text) {
  const full = MILES_CHAINS.exec(text);
  const only = full ? null : MILES_ONLY.exec(text);
  if (!full && !only) return null;
  const miles = Number((full || only)[1]);
  const chains = full ? Number(full[2]) : 0;
  if (chains >= CHAINS_PER_MILE) return null;
  return miles * METRES_PER_MILE + chains * METRES_PER_CHAIN;
}

/** "NAJ2 6.52" / "naj2 6m 52ch" → {lineId, metres}, or {error}. */
export function parseSearch(text) {
  const match = /^\s*([A-Za-z0-9_.-]{1,32})\s+(.+)$/.exec(text || "");
  if (!match) return { error: "type a line and a mileage, e.g. NAJ2 6.52 or NAJ2 6m 52ch" };
  const metres = parseMilesChains(match[2]);
  if (metres === null) return { error: `not a mileage: "${match[2]}" (miles and chains, e.g. 6.52 or 6m 52ch)` };
  return { lineId: match[1].toUpperCase(), metres };
}

export function mu(value) {
  return value === null || value === undefined || !Number.isFinite(value) ? "–" : value.toFixed(3);
}

/** Local wall-clock parts of an instant in the operator's time zone. */
function parts(date, zone) {
  const out = {};
  for (const p of new Intl.DateTimeFormat("en-GB", {
    timeZone: zone, year: "numeric", month: "2-digit", day: "2-digit", hour: "2-digit", minute: "2-digit",
    second: "2-digit", hourCycle: "h23", timeZoneName: "short",
  }).formatToParts(date)) out[p.type] = p.value;
  return out;
}

/** ISO UTC → "2026-11-02 06:10:00" in ``zone`` (for Plotly's zone-less date axes). */
export function plotTime(iso, zone) {
  const p = parts(new Date(iso), zone);
  return `${p.year}-${p.month}-${p.day} ${p.hour}:${p.minute}:${p.second}`;
}

/** ISO UTC → "06:10 GMT" style text in ``zone``, with the date when it is not ``today``. */
export function localTime(iso, zone, today = null) {
  if (!iso) return "–";
  const p = parts(new Date(iso), zone);
  const day = `${p.year}-${p.month}-${p.day}`;
  return `${day === today ? "" : day + " "}${p.hour}:${p.minute} ${p.timeZoneName}`;
}

/** The local hour (0–23) of an instant in ``zone``. */
export function localHour(iso, zone) {
  return Number(parts(new Date(iso), zone).hour);
}

/** Today's local date (YYYY-MM-DD) in ``zone``. */
export function localToday(zone) {
  const p = parts(new Date(), zone);
  return `${p.year}-${p.month}-${p.day}`;
}

/** A YYYY-MM-DD date moved by ``days``. */
export function addDays(isoDate, days) {
  const d = new Date(`${isoDate}T12:00:00Z`);
  d.setUTCDate(d.getUTCDate() + days);
  return d.toISOString().slice(0, 10);
}

export function escapeHtml(text) {
  return String(text).replace(/[&<>"']/g, (c) => ({ "&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;", "'": "&#39;" })[c]);
}
