#!/usr/bin/env bash
# The web map's browser tests drive Debian's Chromium (/usr/bin/chromium) through Playwright;
# no browser is ever downloaded. Installs the Debian package when it is missing. Never fails the
# run by itself, but says so loudly: without a browser the tests skip locally with this reason,
# and FAIL under CI=true (tests/frontend/conftest.py).
set -u
if [ -x /usr/bin/chromium ]; then
  exit 0
fi
echo "ensure-chromium: /usr/bin/chromium is missing; installing Debian's chromium package" >&2
if [ "$(id -u)" -ne 0 ]; then
  echo "ensure-chromium: cannot install chromium: not root (run: apt-get update && apt-get install -y chromium)" >&2
  exit 0
fi
if ! command -v apt-get >/dev/null 2>&1; then
  echo "ensure-chromium: cannot install chromium: no apt-get on this machine" >&2
  exit 0
fi
export DEBIAN_FRONTEND=noninteractive
if apt-get update && apt-get install -y chromium; then
  if [ -x /usr/bin/chromium ]; then
    echo "ensure-chromium: installed $(/usr/bin/chromium --version 2>/dev/null | head -n 1)" >&2
    exit 0
  fi
fi
echo "ensure-chromium: could not install chromium; browser tests will skip (or fail under CI=true)" >&2
exit 0
