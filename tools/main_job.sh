#!/usr/bin/env bash
# The main job: bring up the TaKSIE graph on the sim (bridge, generator, evaluator, policy as separate
# processes, with the committed checkpoints), run four tasks from held-out scenes, and write a report
# with filmstrips to out/main (report.md, taksie/results.jsonl, taksie/filmstrips/).
#
# The scenes are the first held-out demonstration of each task (seed 1: the starts bags/eval begins
# with), generated here in under a minute. The default tasks are four categories whose start TaKSIE
# completed in every 135-start run of the comparison (README, "The main job"); TAKSIE_MAIN_TASKS
# names others (comma-separated).
set -euo pipefail
cd "$(dirname "$0")/.."
source tools/env.sh
TASKS="${TAKSIE_MAIN_TASKS:-turn_on_led,place_in_drawer,push_blue_block_left,lift_red_block_drawer}"
mkdir -p out/main
tools/ros2run taksie_demos generate --out out/main/scenes --per-task 1 --size 64 --wrist-size 0 --workers 1 \
  --seed 1 --tasks ${TASKS//,/ }
tools/ros2run taksie_bringup evaluate --demos out/main/scenes --methods taksie --tasks "$TASKS" \
  --record --out out/main "$@"
