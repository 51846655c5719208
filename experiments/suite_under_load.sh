#!/usr/bin/env bash
# The default test suite N times in a row (default 3) while two busy processes hold the CPUs, as a loaded
# CI machine would: `bash experiments/suite_under_load.sh [N]` from the repo root, in its virtualenv.
set -uo pipefail
cd "$(dirname "$0")/.."
python -c "while True: pass" & BUSY1=$!
python -c "while True: pass" & BUSY2=$!
trap 'kill $BUSY1 $BUSY2' EXIT
failed=0
for i in $(seq 1 "${1:-3}"); do
  echo "run $i: $(date -u +%FT%TZ), $(git rev-parse --short HEAD)"
  pytest -q -p no:cacheprovider | tail -1 || failed=1
done
exit $failed
