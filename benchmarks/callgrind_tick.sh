#!/usr/bin/env bash
# Instructions per lockstep tick by callgrind: (Ir of a 3 s run - Ir of a 1 s run) / 2000, each run after a
# 0.05 s warm-up run in the same process, so start-up and imports cancel.  Deterministic up to the
# interpreter's hash seed (about +-1,000 Ir/tick between processes: docs/benchmarks.md).
#
#   bash benchmarks/callgrind_tick.sh [TREE] [SCHEME]     # TREE: a checkout with its .venv (default: this one)
set -euo pipefail
tree=$(cd "${1:-$(dirname "$0")/..}" && pwd)
scheme=${2:-foh}
out=$(mktemp -d)
trap 'rm -rf "$out"' EXIT
prog="import sys; from rig import runner; from rig.config.load import load_config as L; b = L(); \
runner.run(b.replace(loop={'clock': 'sim', 'duration': 0.05}, sensing={'scheme': '$scheme'})); \
runner.run(b.replace(loop={'clock': 'sim', 'duration': float(sys.argv[1])}, sensing={'scheme': '$scheme'}))"
ir() {
  (cd "$out" && valgrind --tool=callgrind --callgrind-out-file="$out/cg.$1" \
     "$tree/.venv/bin/python" -c "$prog" "$1" >/dev/null 2>"$out/log.$1")
  sed -n 's/^==[0-9]*== Collected : \([0-9]*\)$/\1/p' "$out/log.$1"
}
a=$(ir 1); b=$(ir 3)
echo "$scheme: $(( (b - a) / 2000 )) Ir/tick (1 s run $a Ir, 3 s run $b Ir; tree $tree)"
