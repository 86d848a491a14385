# Sourced by the scripts in this folder: make sure the environment exists, then load it.
ROOT=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
if [ ! -f "$ROOT/env.sh" ] || [ ! -x "$ROOT/.venv/bin/python" ]; then
  "$ROOT/scripts/setup" || exit 1
fi
# shellcheck disable=SC1091
. "$ROOT/env.sh"
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
