#!/usr/bin/env bash
# Three hosts on one machine: builds network namespaces uav, relay and cloud joined by veth
# pairs, flies relay + Cloud + UAV across them, prints the summary, removes the namespaces.
# Needs root.  Extra flags go to the flight, e.g.:  sudo deploy/launch/netns-flight.sh --timing realtime --loss-rate 0.3
# From a checkout it uses the checkout's .venv; elsewhere (a copy from `cloudwing configs`)
# the python3 that has cloudwing installed, or $PY.
set -euo pipefail
HERE="$(cd "$(dirname "$0")" && pwd)"
if [ -z "${PY:-}" ]; then
  if [ -x "$HERE/../../.venv/bin/python" ]; then
    cd "$HERE/../.."
    PY=.venv/bin/python
  else
    PY=python3
  fi
fi
command -v "$PY" >/dev/null || { echo "no $PY: run 'make setup' in a checkout, or set PY" >&2; exit 2; }
exec "$PY" -m cloudwing.deploy.launch.netns "$@"
