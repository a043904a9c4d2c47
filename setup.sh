#!/usr/bin/env bash
# The first command: installs everything into ./venv, builds the workspace, runs the main job.
set -euo pipefail
cd "$(dirname "$0")"
PYTHON=${PYTHON:-python3.11}
if [ ! -x venv/bin/python ]; then
  "$PYTHON" -m venv venv
  touch venv/COLCON_IGNORE  # the venv holds package.xml files of the ROS wheels
fi
venv/bin/python -m pip install --disable-pip-version-check --no-cache-dir -q -r requirements.txt
source tools/env.sh
colcon build --base-paths src --symlink-install --event-handlers console_cohesion- summary+
source tools/env.sh
if [ "${TAKSIE_SKIP_MAIN:-0}" != 1 ]; then
  bash tools/main_job.sh
fi
