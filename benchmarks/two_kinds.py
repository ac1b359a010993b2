"""The two kinds of articulated model side by side: one network d(x, q) and the per-link composition.

    python benchmarks/two_kinds.py --pair tiago-self RUN_SINGLE RUN_LINKS --pair human RUN_SINGLE RUN_LINKS \
        --out docs/two_kinds.md --grid docs/two_kinds_tiago.png

For each body: the evaluation each run recorded (eval.json: the same 200 held-out configurations, seed
[0, 1000003]), the safety margin, the model's size on disk, and the query time of 132 points with gradient at
one thread, both models and the exact distance timed in turn in one run (``redsdf.bench.compare_models``).
The markdown table goes to --out; --grid draws the first pair's pictures (reference configuration) in rows.
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

from redsdf.atomic import write_text
from redsdf.bench import compare_models
from redsdf.compare import TABLE_COLUMNS, figure_grid

KINDS = ("single network", "per-link")


def rows_for(body: str, runs: tuple[Path, Path], repeats: int) -> list[str]:
    """Markdown rows of one body: each kind's bands, margin, size and timing against the exact distance."""
    timing = compare_models([str(r) for r in runs], repeats=repeats)["timings"]
    exact_ms = timing["exact distance"]["median_ms"]
    rows = []
    for kind, run in zip(KINDS, runs):
        report = json.loads((run / "eval.json").read_text())
        cells = [style.format(read(report)) for _, read, style in TABLE_COLUMNS[:-1]]  # no Chamfer here
        margin = report["safety_margin"]["metres"] * 1e3
        size = (run / "model.safetensors").stat().st_size / 2**20
        ms = timing[str(run)]["median_ms"]
        rows.append(f"| {body} | {kind} | " + " | ".join(cells) + f" | {margin:.1f} | {ms:.2f} ({ms / exact_ms:.2f}) "
                    f"| {size:.1f} |")
    rows.append(f"| {body} | exact distance | 0 | 100 % | 0 % | 1 | 0 | 0 | 0 | 0 | 0 | {exact_ms:.2f} (1.00) | |")
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pair", nargs=3, action="append", metavar=("BODY", "SINGLE", "LINKS"), required=True)
    parser.add_argument("--out", type=Path, required=True, help="markdown table")
    parser.add_argument("--grid", type=Path, help="picture grid of the first pair")
    parser.add_argument("--repeats", type=int, default=300)
    args = parser.parse_args()
    header = ("| body | kind | " + " | ".join(c[0] for c in TABLE_COLUMNS[:-1])
              + " | safety margin (mm) | 132 points + gradient, ms (x exact) | size (MB) |")
    lines = [header, "|---|---|" + "---|" * (len(TABLE_COLUMNS) + 2)]
    for body, single, links in args.pair:
        lines += rows_for(body, (Path(single), Path(links)), args.repeats)
    write_text(args.out, "\n".join(lines) + "\n")
    print("\n".join(lines))
    if args.grid:
        _, single, links = args.pair[0]
        with tempfile.TemporaryDirectory() as tmp:
            for kind, run in zip(KINDS, (single, links)):
                (Path(tmp) / kind).symlink_to(Path(run).resolve())
            figure_grid(Path(tmp), KINDS, args.grid)


if __name__ == "__main__":
    main()
