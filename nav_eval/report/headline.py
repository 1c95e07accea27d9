"""Print the benchmark's headline from a nav_eval summary: the verdict sentences, the
headline table and its comparisons (Markdown), as the report's headline section has
them.

    python -m nav_eval.report.headline [artifacts/nav_eval/summary.json]
        [--protocol objectnav] [--stratum hard] [--scenes test|val|evaluated]
"""
from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from nav_eval.report.document import verdict
from nav_eval.report.tables import benchmark_set, comparisons_table, headline_table


def seeds_lines(summary: Mapping[str, Any], protocol: str, stratum: str, group: str | None) -> list[str]:
    """The retrained models' seeds (bench.seeds): each one's SPL per seed and spread, and
    what the intervals then cover (empty with one seed)."""
    s = benchmark_set(summary, protocol, stratum, group) or {}
    spread = s.get("model_seeds") or {}
    if not spread:
        return []
    parts = [f"`{m}` {len(v['SPL'])} seeds, SPL {v['SPL_min']:.3f}–{v['SPL_max']:.3f} (sd {v['SPL_sd']:.3f})"
             for m, v in spread.items()]
    return ["Retraining seeds: " + "; ".join(parts) + ". Each such model is its seeds pooled per episode; "
            "its intervals, and those of every comparison with it, are over scenes and seeds (two-level, "
            "nav_eval.benchmark.stats.two_level_interval); the tests stay on the scenes."]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("summary", nargs="?", default="artifacts/nav_eval/summary.json")
    ap.add_argument("--protocol", default="objectnav")
    ap.add_argument("--stratum", default="hard")
    ap.add_argument("--scenes", default=None, help="scene group (default: the headline's, test)")
    args = ap.parse_args(argv)
    path = Path(args.summary)
    if not path.is_file():
        print(f"{path}: not found (run `pipeline run all` first)", file=sys.stderr)
        return 2
    summary = json.loads(path.read_text(encoding="utf-8"))
    bench = summary.get("benchmark", {})
    if args.protocol not in bench.get("protocols", {}):
        print(f"{path}: no benchmark of protocol {args.protocol!r}", file=sys.stderr)
        return 2
    group = bench.get("headline_split") if args.scenes is None else (None if args.scenes == "evaluated"
                                                                      else args.scenes)
    for line in [*verdict(summary, args.protocol, args.stratum, group),
                 *seeds_lines(summary, args.protocol, args.stratum, group)]:
        print(line + "\n")
    print(headline_table(summary, args.protocol, args.stratum, group).markdown())
    print(comparisons_table(summary, args.protocol, args.stratum, group=group).markdown())
    return 0


if __name__ == "__main__":
    sys.exit(main())
