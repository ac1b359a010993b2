"""The two kinds of articulated model side by side: one network d(x, q) and the per-link composition.

    python benchmarks/two_kinds.py --pair tiago-self RUN_SINGLE RUN_LINKS --pair human RUN_SINGLE RUN_LINKS \
        --out docs/two_kinds.md --grid docs/two_kinds_tiago.png

For each body: the evaluation each run recorded (eval.json: the same 200 held-out configurations, seed
[0, 1000003]), the safety margin, the model's size on disk, and the query time of 132 points with gradient at
one thread, both models and the exact distance timed in turn in one run (``redsdf.evaluation.bench.compare_models``).
With --voxels, a voxel cache of the exact distance (``redsdf.model.voxels``, one grid per rigid group, 10 cm
padding) is built, evaluated on the same configurations and timed beside them.
The markdown table goes to --out; --grid draws the first pair's pictures (reference configuration) in rows.
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

from redsdf.atomic import write_text
from redsdf.evaluation.bench import compare_models
from redsdf.fitting.compare import TABLE_COLUMNS, figure_grid

KINDS = ("single network", "per-link")
GRID = (("zero_level.png", "0-level mesh"), ("slice_x.png", "x plane"), ("slice_y.png", "y plane"),
        ("slice_z.png", "z plane"))


def voxel_report(runs: tuple[Path, Path], spacing: float, out: Path):
    """The voxel cache of the first run's body (``spacing`` metres, 10 cm padding) and its evaluation on the
    same held-out configurations, kept in ``out`` (voxels-eval.json) so that a rerun only rebuilds the grids."""
    from redsdf.evaluation.evaluate import EvalConfig, evaluate_configurations, write_report
    from redsdf.evaluation.evaluate import body_for
    from redsdf.fitting.fit import held_out_configurations
    from redsdf.model import checkpoint
    from redsdf.model.voxels import voxel_link_field

    body = body_for(checkpoint.load(runs[0]))
    field = voxel_link_field(body, spacing=spacing)
    report_path = out / f"{body.name}-voxels-eval.json"
    if not report_path.exists():
        count = json.loads((runs[0] / "eval.json").read_text())["configurations"]["count"]
        report = evaluate_configurations(field, body, held_out_configurations(body, count),
                                         EvalConfig(chamfer_resolution=0), progress=True)
        write_report(report, report_path)
    return field, json.loads(report_path.read_text())


def rows_for(body: str, runs: tuple[Path, Path], repeats: int, voxels: float | None, out: Path) -> list[str]:
    """Markdown rows of one body: each kind's bands, margin, size and timing against the exact distance."""
    named = {kind: str(run) for kind, run in zip(KINDS, runs)}
    reports = {kind: json.loads((run / "eval.json").read_text()) for kind, run in zip(KINDS, runs)}
    sizes = {kind: (run / "model.safetensors").stat().st_size / 2**20 for kind, run in zip(KINDS, runs)}
    if voxels:
        kind = f"voxel cache ({voxels * 1e3:g} mm)"
        named[kind], reports[kind] = voxel_report(runs, voxels, out)
        sizes[kind] = named[kind].metadata["voxels"]["bytes"] / 2**20
    timing = compare_models(named, repeats=repeats)["timings"]
    exact_ms = timing["exact distance"]["median_ms"]
    rows = []
    for kind, report in reports.items():
        cells = [style.format(read(report)) for _, read, style in TABLE_COLUMNS[:-1]]  # no Chamfer here
        margin = report["safety_margin"]["metres"] * 1e3
        ms = timing[kind]["median_ms"]
        rows.append(f"| {body} | {kind} | " + " | ".join(cells) + f" | {margin:.1f} | {ms:.2f} ({ms / exact_ms:.2f}) "
                    f"| {sizes[kind]:.1f} |")
    rows.append(f"| {body} | exact distance | 0 | 100 % | 0 % | 1 | 0 | 0 | 0 | 0 | 0 | {exact_ms:.2f} (1.00) | |")
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pair", nargs=3, action="append", metavar=("BODY", "SINGLE", "LINKS"), required=True)
    parser.add_argument("--out", type=Path, help="markdown table")
    parser.add_argument("--grid", type=Path, help="picture grid of the first pair")
    parser.add_argument("--pictures", default="pictures", help="the runs' picture folder the grid shows "
                        "(one written by `redsdf plot RUN --out RUN/NAME --q ...` for another configuration)")
    parser.add_argument("--repeats", type=int, default=300)
    parser.add_argument("--voxels", type=float, metavar="METRES", help="also a voxel cache of this spacing")
    parser.add_argument("--grid-only", action="store_true", help="only draw the grid (no evaluation, no timing)")
    args = parser.parse_args()
    header = ("| body | kind | " + " | ".join(c[0] for c in TABLE_COLUMNS[:-1])
              + " | safety margin (mm) | 132 points + gradient, ms (x exact) | size (MB) |")
    lines = [header, "|---|---|" + "---|" * (len(TABLE_COLUMNS) + 2)]
    if not args.grid_only:
        if args.out is None:
            parser.error("--out is needed unless --grid-only")
        for body, single, links in args.pair:
            lines += rows_for(body, (Path(single), Path(links)), args.repeats, args.voxels, args.out.parent)
        write_text(args.out, "\n".join(lines) + "\n")
        print("\n".join(lines))
    if args.grid:
        _, single, links = args.pair[0]
        with tempfile.TemporaryDirectory() as tmp:
            for kind, run in zip(KINDS, (single, links)):
                (Path(tmp) / kind).mkdir()
                (Path(tmp) / kind / "pictures").symlink_to((Path(run) / args.pictures).resolve())
            figure_grid(Path(tmp), KINDS, args.grid, columns=GRID)


if __name__ == "__main__":
    main()
