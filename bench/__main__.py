"""Run every benchmark module and write one report (markdown and JSON) in bench/results/.

Each ``bench/bench_<area>.py`` exposes ``run(quick: bool) -> list[Section]`` where a section is a dict
``{"title": str, "note": str, "columns": [...], "rows": [[...], ...]}``. Figures are medians unless a
column says otherwise; peers are run in the same process so that ratios are fair.
"""

from __future__ import annotations

import argparse
import importlib
import json
import platform
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent


def _modules(only: list[str]) -> list[str]:
    names = sorted(p.stem for p in HERE.glob("bench_*.py"))
    if only:
        names = [n for n in names if any(o in n for o in only)]
    return names


def _markdown(sections: list[dict]) -> str:
    out = [
        "# dmpd benchmarks",
        "",
        f"Python {platform.python_version()} on {platform.machine()}, {time.strftime('%Y-%m-%d %H:%M:%S')}",
        "",
    ]
    for sec in sections:
        out += [f"## {sec['title']}", ""]
        if sec.get("note"):
            out += [sec["note"], ""]
        cols = sec["columns"]
        out.append("| " + " | ".join(cols) + " |")
        out.append("|" + "---|" * len(cols))
        for row in sec["rows"]:
            out.append("| " + " | ".join(str(c) for c in row) + " |")
        out.append("")
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench", description=__doc__)
    ap.add_argument("only", nargs="*", help="run only modules whose name contains one of these")
    ap.add_argument("--quick", action="store_true", help="fewer repetitions (smoke run)")
    ap.add_argument("--soak", type=float, default=None, help="generator soak duration in seconds")
    ap.add_argument("--seeds", type=int, default=None, help="render seeds per case (played's sweep)")
    ap.add_argument("--out", type=Path, default=HERE / "results", help="report directory")
    args = ap.parse_args(argv)
    if args.seeds is not None and args.seeds < 1:
        ap.error(f"--seeds: must be >= 1, got {args.seeds}")
    sections: list[dict] = []
    for name in _modules(args.only):
        mod = importlib.import_module(f"bench.{name}")
        print(f"== {name}", file=sys.stderr, flush=True)
        kwargs = {"quick": args.quick}
        if args.soak is not None and "soak" in mod.run.__code__.co_varnames:
            kwargs["soak"] = args.soak
        if args.seeds is not None and "seeds" in mod.run.__code__.co_varnames:
            kwargs["seeds"] = args.seeds
        sections += mod.run(**kwargs)
    args.out.mkdir(parents=True, exist_ok=True)
    md = _markdown(sections)
    (args.out / "report.md").write_text(md + "\n")
    (args.out / "report.json").write_text(json.dumps(sections, indent=2) + "\n")
    print(md)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
