// Starts the map's first requests before plotly.js (≈ 4.7 MB to parse) runs, so that the server
// answers while the browser is busy. network-map.js takes these promises when they match.
"use strict";
(function () {
  var API = "/api/v1";
  function json(url) {
    return window.adhesionFetch(url, { headers: { Accept: "application/json" } }).then(function (r) {
      if (!r.ok) throw new Error(url.split("?")[0] + ": " + r.status);
      return r.json();
    });
  }
  var q = new URLSearchParams(location.search);
  var view = q.get("view") || "daily";
  var summary = json(API + "/summary");
  var first = null;
  if (view === "daily" || view === "worse" || view === "live") {
    var params = new URLSearchParams();
    var date = q.get("date");
    var direction = q.get("direction");
    var hour = view === "live" ? null : q.get("hour");
    var build = function (day) {
      params.set("date", day);
      if (direction === "increasing" || direction === "decreasing") params.set("direction", direction);
      if (hour !== null && /^\d{1,2}$/.test(hour) && Number(hour) <= 23) params.set("hour", String(Number(hour)));
      return API + "/map/daily?" + params.toString();
    };
    if (date && /^\d{4}-\d{2}-\d{2}$/.test(date)) {
      var url = build(date);
      first = { url: url, body: json(url) };
    } else {
      first = { url: null, body: null };
      first.ready = summary.then(function (s) {
        first.url = build(s.date);
        first.body = json(first.url);
        return first;
      });
    }
  }
  window.adhesionPrefetch = { summary: summary, network: json(API + "/map/network"), first: first };
  // Nobody else will read these if the module fails; keep unhandled rejections quiet.
  summary.catch(function () {});
})();
