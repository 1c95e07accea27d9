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
from pathlib import Path

from nav_eval.report.document import verdict
from nav_eval.report.tables import comparisons_table, headline_table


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
    for line in verdict(summary, args.protocol, args.stratum, group):
        print(line + "\n")
    print(headline_table(summary, args.protocol, args.stratum, group).markdown())
    print(comparisons_table(summary, args.protocol, args.stratum, group=group).markdown())
    return 0


if __name__ == "__main__":
    sys.exit(main())
