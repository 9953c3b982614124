#!/usr/bin/env bash
# Install everything the tests need (Debian's chromium for the browser tests, Node.js and the
# TypeScript MCAP libraries for the second MCAP reader, the package with its test extras) and run
# the test suite, in parallel. Used by the README and by .ci/run.
set -euo pipefail
cd "$(dirname "$0")/.."
if ! command -v chromium >/dev/null 2>&1; then
  if [ "$(id -u)" = 0 ]; then
    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null
  else
    sudo apt-get update -qq && sudo DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null
  fi
fi
if ! command -v npm >/dev/null 2>&1; then
  if [ "$(id -u)" = 0 ]; then
    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq nodejs npm >/dev/null
  else
    sudo apt-get update -qq && sudo DEBIAN_FRONTEND=noninteractive apt-get install -y -qq nodejs npm >/dev/null
  fi
fi
(cd tests/js && npm install --no-audit --no-fund --silent)
python3 -m pip install -q -e ".[test]"
# Three pytest-xdist workers on a 2-core machine: the tests spend much of their time waiting for
# real processes, Zenoh sessions and a browser (even three workers kept only 1.4 of the 2 cores
# busy, by /usr/bin/time), so a third worker uses that time (VDAMP_TEST_WORKERS=N for another
# number, 0 for none); --dist loadgroup keeps the tests
# sharing a module-scoped fixture on one worker, and the browser tests on one worker, one tab at
# a time (tests/conftest.py)
python3 -m pytest -n "${VDAMP_TEST_WORKERS:-3}" --dist loadgroup "$@"
