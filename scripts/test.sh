#!/usr/bin/env bash
# Set up the venv and run the whole test suite (the command the README and CI use).
# Extra arguments go to pytest, e.g. `scripts/test.sh -m "not slow"` for a quick run.
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$here"
bash scripts/setup.sh
# shellcheck source=ros_env.sh
source scripts/ros_env.sh
echo "ROS_DOMAIN_ID=$ROS_DOMAIN_ID ROS_AUTOMATIC_DISCOVERY_RANGE=$ROS_AUTOMATIC_DISCOVERY_RANGE"
exec .venv/bin/python -m pytest "$@"
