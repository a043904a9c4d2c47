#!/usr/bin/env bash
# The main job: bring up the sim bridge, open the drawer by a scripted motion, save before/after.
set -euo pipefail
cd "$(dirname "$0")/.."
source tools/env.sh
mkdir -p out/main
tools/ros2run taksie_sim_bridge open_drawer --out out/main "$@"
