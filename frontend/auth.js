// The API token of a deployment that requires one (docs/security.md): kept in this browser's
// localStorage, sent as a Bearer header, asked for once when the server answers 401. The demo on
// localhost runs open and never asks. EventSource cannot send headers: its URL carries the token.
"use strict";
(function () {
  var KEY = "adhesion.apiToken";
  var asking = null;

  function token() {
    try { return localStorage.getItem(KEY) || ""; } catch (e) { return ""; }
  }

  function withToken(options) {
    var copy = Object.assign({}, options || {});
    var headers = new Headers(copy.headers || {});
    var current = token();
    if (current) headers.set("Authorization", "Bearer " + current);
    copy.headers = headers;
    return copy;
  }

  function askOnce() {  // one prompt for every request refused at the same moment
    if (!asking) {
      asking = new Promise(function (resolve) {
        var entered = window.prompt("This server needs an API token (adhesion token create --name map --scope read):", "");
        if (entered && entered.trim()) {
          try { localStorage.setItem(KEY, entered.trim()); } catch (e) { /* private mode: this page only */ }
        }
        resolve(Boolean(entered && entered.trim()));
        setTimeout(function () { asking = null; }, 0);
      });
    }
    return asking;
  }

  window.adhesionFetch = function (url, options) {
    return fetch(url, withToken(options)).then(function (response) {
      if (response.status !== 401) return response;
      return askOnce().then(function (entered) { return entered ? fetch(url, withToken(options)) : response; });
    });
  };

  window.adhesionStreamUrl = function (url) {
    var current = token();
    if (!current) return url;
    return url + (url.indexOf("?") < 0 ? "?" : "&") + "access_token=" + encodeURIComponent(current);
  };
})();
