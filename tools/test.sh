#!/usr/bin/env bash
# Every test: colcon test over the packages (their test/ folders), then the
# cross-package system tests in tests/.  Exits non-zero on any failure and
# when no test ran at all (pytest's "no tests" exit 5 counts as failure).
set -uo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
# shellcheck disable=SC1091
source tools/env.sh
# Tests talk only over localhost, in a domain of their own.
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
export ROS_DOMAIN_ID="${GERM_TEST_DOMAIN_ID:-$((100 + RANDOM % 100))}"
export OMP_NUM_THREADS="${OMP_NUM_THREADS:-1}"
# Every run starts without cached sentence embeddings, as on a fresh machine: the nodes'
# first instruction then needs the sentence model, which once stalled policy_node there.
GERM_TEXT_CACHE="$(mktemp -d -t germ-test-text.XXXXXX)"
export GERM_TEXT_CACHE
trap 'rm -rf "$GERM_TEXT_CACHE"' EXIT
results="$ROOT/log/test-results"
rm -rf "$results"; mkdir -p "$results"

echo "== colcon test (domain $ROS_DOMAIN_ID)"
colcon --log-base log test --return-code-on-test-failure --event-handlers console_direct+ \
  --pytest-args -p no:cacheprovider -q "$@"
colcon_rc=$?

echo "== system tests (tests/)"
python -m pytest -p no:cacheprovider -q --junitxml="$results/system.xml" tests "$@"
sys_rc=$?

# One summary over every junit file, and a loud failure when nothing ran.
python - "$ROOT" <<'PY'
import glob, sys, xml.etree.ElementTree as ET
root = sys.argv[1]
files = glob.glob(f"{root}/build/*/pytest.xml") + glob.glob(f"{root}/log/test-results/*.xml")
tot = fail = skip = 0
for f in files:
    for s in ET.parse(f).getroot().iter("testsuite"):
        tot += int(s.get("tests", 0)); skip += int(s.get("skipped", 0))
        fail += int(s.get("failures", 0)) + int(s.get("errors", 0))
print(f"germ test: {tot - fail - skip} passed, {fail} failed, {skip} skipped")
sys.exit(1 if tot == 0 else 0)
PY
sum_rc=$?
if [ "$colcon_rc" -ne 0 ] || [ "$sys_rc" -ne 0 ] || [ "$sum_rc" -ne 0 ]; then
  echo "germ test: FAILED (colcon=$colcon_rc system=$sys_rc summary=$sum_rc)" >&2
  exit 1
fi
