"""Generate docs/comparison.md and docs/comparison/*.png (every shipped profile x every controller).

Run: ``python benchmarks/comparison_doc.py [--samples 40] [--seed 1] [--dask local:2] [--out docs/comparison.md]``
"""

from __future__ import annotations

import argparse
import sys


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="docs/comparison.md")
    ap.add_argument("--samples", type=int, default=40)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--dask", default=None, help="local[:N] or tcp://HOST:PORT")
    ap.add_argument("--profile", action="append", default=None, help="only this profile (repeatable)")
    a = ap.parse_args(argv)
    from bench.study.dask_exec import chunk_runs_for, open_executor
    from bench.study.doc import write_comparison

    cmd = "python benchmarks/comparison_doc.py " + " ".join(argv if argv is not None else sys.argv[1:])
    with open_executor(a.dask) as ex:
        out = write_comparison(a.out, samples=a.samples, seed=a.seed, profiles=a.profile, executor=ex,
                               chunk=chunk_runs_for(ex, a.samples), command=cmd.strip(),
                               progress=lambda n: print(f"{n} ...", file=sys.stderr, flush=True))
    print(out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
