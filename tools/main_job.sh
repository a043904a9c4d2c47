#!/usr/bin/env bash
# The main job: bring up the TaKSIE graph on the sim (bridge, generator, evaluator, policy as separate
# processes, with the committed checkpoints), run a few tasks from the sample demos' scenes, and
# write a report with filmstrips to out/main (report.md, taksie/results.jsonl, taksie/filmstrips/).
set -euo pipefail
cd "$(dirname "$0")/.."
source tools/env.sh
mkdir -p out/main
tools/ros2run taksie_bringup evaluate --demos bags/sample --methods taksie \
  --tasks "${TAKSIE_MAIN_TASKS:-open_drawer,move_slider_left,turn_on_led,turn_on_lightbulb}" \
  --record --out out/main "$@"
