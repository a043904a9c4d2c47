#!/usr/bin/env bash
# The second command: every package's pytest suite (through colcon) and the graph-level tests.
# Exits non-zero when any test fails.
set -euo pipefail
cd "$(dirname "$0")"
source tools/env.sh
status=0
colcon test --base-paths src --return-code-on-test-failure --event-handlers console_direct+ || status=1
colcon test-result --verbose || status=1
python -m pytest -q --durations=8 tests || status=1
exit $status
