"""A benchmark JSON as a Markdown table (for the README):

    python -m benchmarks.markdown [results/bench.json]
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

from benchmarks.__main__ import TARGETS, fmt


def markdown(report: dict) -> str:
    targets = {name: (op, value) for name, op, value, _ in TARGETS}
    rows = ["| benchmark | figure | unit | median | q1..q3 | n | target |",
            "|---|---|---|---|---|---|---|"]
    for bench, entry in report["benchmarks"].items():
        if entry.get("error"):
            rows.append(f"| {bench} | failed: {entry['error']} | | | | | |")
        for f in entry["figures"]:
            target = ""
            if f["name"] in targets:
                op, value = targets[f["name"]]
                met = {"<=": f["median"] <= value, ">=": f["median"] >= value,
                       "<": f["median"] < value}[op]
                target = f"{op} {fmt(value)}: {'met' if met else '**not met**'}"
            rows.append(f"| `{f['name']}` | {f['figure'].strip()} | {f['unit']} | "
                        f"{fmt(f['median'])} | {fmt(f['q1'])}..{fmt(f['q3'])} | {f['n']} | "
                        f"{target} |")
    return "\n".join(rows)


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    path = Path(args[0] if args else "results/bench.json")
    print(markdown(json.loads(path.read_text())))
    return 0


if __name__ == "__main__":
    sys.exit(main())
