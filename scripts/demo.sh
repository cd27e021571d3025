#!/usr/bin/env bash
# README command 1: set up the venv, start vi_planner_node on the default configuration,
# make one plan with the small client (it prints a summary), stop the node with SIGINT.
# Extra arguments go to the client, e.g. `scripts/demo.sh --goal 2 1 0.5 0`.
# VI_PLANNER_LOG_DIR, if set, overrides the log_dir parameter (the tests use it).
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$here"
bash scripts/setup.sh
# shellcheck source=ros_env.sh
source scripts/ros_env.sh   # loopback-only discovery, private ROS_DOMAIN_ID, AMENT_PREFIX_PATH
echo "ROS_DOMAIN_ID=$ROS_DOMAIN_ID ROS_AUTOMATIC_DISCOVERY_RANGE=$ROS_AUTOMATIC_DISCOVERY_RANGE"

node_args=(--ros-args --params-file config/planner.yaml)
if [ -n "${VI_PLANNER_LOG_DIR:-}" ]; then node_args+=(-p "log_dir:=$VI_PLANNER_LOG_DIR"); fi
.venv/bin/python -m vi_planner.ros.node "${node_args[@]}" &
node_pid=$!
stop_node() {
  if kill -0 "$node_pid" 2>/dev/null; then
    kill -INT "$node_pid"
    # SIGINT is a clean stop; escalate only if the node hangs.
    for _ in $(seq 50); do kill -0 "$node_pid" 2>/dev/null || break; sleep 0.1; done
    kill -0 "$node_pid" 2>/dev/null && kill -KILL "$node_pid"
  fi
  wait "$node_pid" 2>/dev/null
}
trap 'stop_node || true' EXIT

client_rc=0
.venv/bin/python -m vi_planner.ros.client --timeout 60 "$@" || client_rc=$?
trap - EXIT
node_rc=0
stop_node || node_rc=$?
echo "vi_planner demo: client exit code $client_rc, node stopped with exit code $node_rc"
[ "$client_rc" -eq 0 ] && [ "$node_rc" -eq 0 ]
