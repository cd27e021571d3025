# Source this file: loopback-only ROS 2 discovery, a private domain id, and the venv
# as an ament prefix (the PyPI wheels do not set AMENT_PREFIX_PATH themselves).
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
if [ -z "${ROS_DOMAIN_ID:-}" ]; then
  # 1..100, derived from this shell's pid so parallel runs do not see each other.
  export ROS_DOMAIN_ID=$(( ($$ % 100) + 1 ))
fi
_vi_root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
if [ -d "$_vi_root/.venv" ]; then
  export AMENT_PREFIX_PATH="$_vi_root/.venv${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}"
fi
unset _vi_root
