#!/bin/bash
# Start-up of the hydroarc command, an earlier revision against the working tree, run
# alternately in one script (absolute times on a shared machine are noise; the pairs are not).
#
#   benchmarks/cli_ab.sh REV [ROUNDS]      e.g. benchmarks/cli_ab.sh 5140e20 3
#
# REV is checked out in a temporary git worktree; both sides run with the same interpreter
# (PYTHON, default .venv/bin/python) and PYTHONPATH pointing at their own tree. Prints wall
# seconds and exit codes per command, the load average before and after.
set -u
REV=${1:?usage: benchmarks/cli_ab.sh REV [ROUNDS]}
ROUNDS=${2:-3}
HERE=$(cd "$(dirname "$0")/.." && pwd)
PY=${PYTHON:-$HERE/.venv/bin/python}
WT=$(mktemp -d)
OUT=$(mktemp -d)
trap 'git -C "$HERE" worktree remove --force "$WT" >/dev/null 2>&1; rm -rf "$OUT"' EXIT
git -C "$HERE" worktree add -f --detach "$WT" "$REV" -q || exit 2
run() {  # tree, args...
  local d=$1; shift
  local t0 t1 rc
  t0=$(date +%s.%N)
  (cd "$d" && PYTHONPATH="$d" "$PY" -c "import sys; from hydroarc.cli import main; sys.exit(main(sys.argv[1:]))" "$@" >/dev/null 2>&1)
  rc=$?
  t1=$(date +%s.%N)
  printf "%.2f s (exit %d)" "$(echo "$t1 - $t0" | bc)" "$rc"
}
echo "load before: $(cut -d' ' -f1-3 /proc/loadavg); $REV against the working tree ($(git -C "$HERE" rev-parse --short HEAD)+)"
CMDS=("--help"
      "export data/gains_arc_paper.json --format json --force --out $OUT/g.json"
      "export data/gains_arc_paper.json --format c-header --force --out $OUT/g.h"
      "simulate --no-such-flag" "tune --help" "tune --no-such-flag" "sweep --no-such-flag"
      "identify --no-such-flag" "pipeline --help")
for round in $(seq "$ROUNDS"); do
  for what in "${CMDS[@]}"; do
    # shellcheck disable=SC2086
    echo "round $round  hydroarc $what :  before $(run "$WT" $what)   after $(run "$HERE" $what)"
  done
done
echo "load after: $(cut -d' ' -f1-3 /proc/loadavg)"
