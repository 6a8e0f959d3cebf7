"""Score per module from ``mutmut results --all true`` (stdin); used by benchmarks/mutation.sh.

    mutmut results --all true | python benchmarks/mutation_summary.py bench.control.resclf ...

Killed: the tests failed (or timed out, or a type check caught it). Score = killed / (all - skipped);
mutants no test reaches count as survivors. Survivors are printed with their diff (``mutmut show``).
"""

from __future__ import annotations

import os
import subprocess
import sys
from collections import Counter

KILLED = {"killed", "timeout", "caught by type check"}
NOT_COUNTED = {"skipped"}


def parse(lines: list[str]) -> dict[str, str]:
    """{mutant name: status} from ``mutmut results --all true`` lines ("    name: status")."""
    out: dict[str, str] = {}
    for line in lines:
        name, sep, status = line.strip().rpartition(": ")
        if sep and name:
            out[name] = status
    return out


def module_of(name: str) -> str:
    """``bench.control.resclf.xǁResClfQpǁsolve__mutmut_3`` -> ``bench.control.resclf``."""
    parts = name.split(".")
    return ".".join(parts[:-1])


def main(argv: list[str]) -> int:
    results = parse(sys.stdin.read().splitlines())
    modules = argv or sorted({module_of(n) for n in results})
    survivors: list[str] = []
    print(f"{'module':32s} {'mutants':>8s} {'killed':>8s} {'survived':>9s} {'score':>7s}  other")
    for mod in modules:
        mine = {n: s for n, s in results.items() if module_of(n) == mod}
        counts = Counter(mine.values())
        total = sum(v for k, v in counts.items() if k not in NOT_COUNTED)
        killed = sum(counts[k] for k in KILLED)
        surv = sorted(n for n, s in mine.items() if s not in KILLED | NOT_COUNTED)
        survivors += surv
        other = ", ".join(f"{k} {v}" for k, v in sorted(counts.items()) if k not in KILLED | {"survived"})
        score = f"{100.0 * killed / total:6.1f}%" if total else "   n/a"
        print(f"{mod:32s} {total:8d} {killed:8d} {len(surv):9d} {score}  {other}")
    if survivors:
        print(f"\nsurviving mutants ({len(survivors)}); equivalent ones are listed in docs/mutation.md:")
        for n in survivors:
            diff = subprocess.run([os.environ.get("MUTMUT", "mutmut"), "show", n], capture_output=True,
                                  text=True).stdout
            print(diff.rstrip() or f"# {n}: {results[n]}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
