#!/usr/bin/env bash
# Mutation testing of the safety-critical modules against the fast unit tests (docs/mutation.md).
#
#   benchmarks/mutation.sh [MODULE ...]     MODULE: bench/control/resclf.py or bench.control.resclf
#
# Needs the optional tool: .venv/bin/pip install -e '.[mutation]'. The modules and the test files
# are configured in pyproject.toml ([tool.mutmut]); results are cached in mutants/ (a module whose
# code and tests did not change is not run again). Prints, per module, the mutants killed and the
# score, then every surviving mutant with its diff. Exit 0 whatever the score: this prints figures.
set -euo pipefail
cd "$(dirname "$0")/.."
MUTMUT=${MUTMUT:-.venv/bin/mutmut}
PY=${PYTHON:-.venv/bin/python}
if [ ! -x "$MUTMUT" ]; then
  echo "mutation.sh: $MUTMUT not found: install it with .venv/bin/pip install -e '.[mutation]'" >&2
  exit 2
fi
DEFAULT=(bench/control/resclf.py bench/protocol/codec.py plant_emulator/core.py bench/report/metrics.py
         bench/driver/core.py bench/driver/law.py bench/protocol/e2e.py bench/protocol/layout.py)
[ $# -gt 0 ] || set -- "${DEFAULT[@]}"

names=()
for m in "$@"; do
  n=${m%.py}
  n=${n//\//.}
  f=${n//.//}.py
  if [ ! -f "$f" ]; then
    echo "mutation.sh: $m: no such module ($f)" >&2
    exit 2
  fi
  if ! grep -q "\"$f\"" pyproject.toml; then
    echo "mutation.sh: $m: not in [tool.mutmut] only_mutate of pyproject.toml" >&2
    exit 2
  fi
  names+=("$n")
done

log=$(mktemp)
trap 'rm -f "$log"' EXIT
for n in "${names[@]}"; do
  echo "mutating $n ..." >&2
  if ! nice -n 19 "$MUTMUT" run "$n.*" >"$log" 2>&1; then
    echo "mutation.sh: mutmut run failed for $n:" >&2
    tail -n 30 "$log" >&2
    exit 3
  fi
done

"$MUTMUT" results --all true 2>/dev/null | MUTMUT="$MUTMUT" "$PY" benchmarks/mutation_summary.py "${names[@]}"
