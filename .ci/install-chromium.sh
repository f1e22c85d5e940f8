#!/usr/bin/env bash
# Install Debian's chromium (headless browser for tests/test_report_browser.py) when it is missing.
# Idempotent: exits 0 at once when /usr/bin/chromium is there. A failed install only warns, so CI
# still runs (the browser test then skips and says why).
set -u
if command -v chromium >/dev/null 2>&1 || [ -x /usr/bin/chromium ]; then
  echo "chromium present: $(chromium --version 2>/dev/null || echo /usr/bin/chromium)"
  exit 0
fi
SUDO=""
if [ "$(id -u)" != "0" ]; then
  if command -v sudo >/dev/null 2>&1; then SUDO="sudo -n"; else
    echo "warning: not root and no sudo; cannot install chromium (browser test will skip)" >&2
    exit 0
  fi
fi
export DEBIAN_FRONTEND=noninteractive
if ! { $SUDO apt-get update -qq && $SUDO apt-get install -y -qq --no-install-recommends chromium; }; then
  echo "warning: apt-get install chromium failed (browser test will skip)" >&2
  exit 0
fi
echo "installed: $(chromium --version 2>/dev/null)"
