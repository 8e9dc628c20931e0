#!/usr/bin/env bash
# Three hosts on one machine: builds network namespaces uav, relay and cloud joined by veth
# pairs, flies relay + Cloud + UAV across them, prints the summary, removes the namespaces.
# Needs root.  Extra flags go to the flight, e.g.:  sudo deploy/launch/netns-flight.sh --timing realtime --loss-rate 0.3
set -euo pipefail
cd "$(dirname "$0")/../.."
PY=${PY:-.venv/bin/python}
[ -x "$PY" ] || { echo "run 'make setup' first (no $PY)" >&2; exit 2; }
exec "$PY" -m deploy.launch.netns "$@"
