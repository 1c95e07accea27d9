"""Fuzz acquire + extract through the real engine with more cases than CI, and print
the counts for docs/RELIABILITY.md: inputs tried, outcomes by kind.

    .venv/bin/python benchmarks/fuzz.py [--examples 3000] [--seed 0]

Each case mutates real AI2-THOR 5.0 scene dumps (../shared/data/ai2thor5_dumps,
trimmed, in the three dump forms) and/or the data/extract params, runs
`pipeline run extract` in a throwaway copy of this checkout, and checks the contract
of tests/support/fuzzing.py (exit 0 with valid outputs, or a clean error naming the
file or key with outputs and lock untouched). A broken contract stops the run with
the failing case.
"""
from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--examples", type=int, default=3000)
    ap.add_argument("--seed", type=int, default=0, help="hypothesis seed (the CI test is derandomized)")
    args = ap.parse_args()
    from hypothesis import HealthCheck, given, seed, settings

    from tests.support.fuzzing import FuzzProject, cases

    shared = Path(os.environ.get("SPATIAL_SHARED_DATA", ROOT.parent / "shared" / "data"))
    with tempfile.TemporaryDirectory(prefix="fuzz-") as tmp:
        fp = FuzzProject.create(Path(tmp), shared)
        t0 = time.perf_counter()

        @seed(args.seed)
        @settings(max_examples=args.examples, deadline=None, database=None, suppress_health_check=list(HealthCheck))
        @given(cases(fp.base))
        def one(case: tuple[str, dict, list[str]]) -> None:
            fp.check(*case)

        one()
        seconds = time.perf_counter() - t0
    total = sum(fp.outcomes.values())
    ok = fp.outcomes["ok"]
    params = fp.outcomes["params refused (exit 2)"]
    print(f"inputs tried: {total} (hypothesis seed {args.seed}, {seconds:.0f} s, {total / seconds:.1f} runs/s)")
    print(f"  exit 0, outputs valid:                         {ok}")
    print(f"  exit 2, param refused before any stage ran:    {params}")
    print(f"  exit 1, scene input refused in a stage:        {total - ok - params}")
    print("  tracebacks: 0; outputs or lock changed by a failed run: 0; contract violations: 0")
    print("refusals by field:")
    for kind, n in fp.outcomes.most_common():
        if kind.startswith("input refused"):
            print(f"  {n:6d}  {kind.split(': ', 1)[1]}")


if __name__ == "__main__":
    main()
