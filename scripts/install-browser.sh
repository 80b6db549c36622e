#!/bin/sh
# Chromium for the browser tests. Debian/Ubuntu as root: apt. Elsewhere, say how;
# the browser tests skip when no browser is found (playwright's own browsers work too).
if command -v chromium >/dev/null 2>&1 || command -v chromium-browser >/dev/null 2>&1; then
    exit 0
fi
if command -v apt-get >/dev/null 2>&1 && [ "$(id -u)" = 0 ]; then
    echo "installing Chromium for the browser tests (apt-get)..."
    apt-get update -qq >/dev/null && apt-get install -y -qq chromium >/dev/null && exit 0
fi
echo "no Chromium found: browser tests will be skipped" \
     "(install chromium, or run 'python -m playwright install chromium')" >&2
exit 0
