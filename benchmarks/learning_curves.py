"""Near-surface validation error against training minutes, from the training logs of finished runs.

    python benchmarks/learning_curves.py --out docs/training_curves.png RUN [RUN ...]

Each RUN is a model folder written by `redsdf train`, `redsdf fit` or `redsdf compare` (it holds
training_log.json, and eval.json when it was evaluated); a compare folder is expanded into its methods. Plots the
validation near-surface MAE (rows within 3 cm) of every epoch against the wall-clock minutes trained, and prints
a markdown table: steps, minutes, the best validation near MAE, and the evaluation's near MAE and sign accuracy
3-10 mm where there is one.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def runs_in(path: Path) -> list[Path]:
    """The model folders under ``path``: itself, or the methods (and seeds) of a compare folder."""
    if (path / "training_log.json").exists():
        return [path]
    return sorted(p.parent for p in path.glob("*/training_log.json")) + \
        sorted(p.parent for p in path.glob("*/seed-*/training_log.json"))


def label(run: Path) -> str:
    """The run's name with the folder it came from: ``choices-a/redsdf``, ``compare/redsdf/seed-1``."""
    if run.name.startswith("seed-"):
        return f"{run.parent.parent.name}/{run.parent.name}/{run.name}"
    return f"{run.parent.name}/{run.name}"


def row(run: Path) -> str:
    log = json.loads((run / "training_log.json").read_text())
    steps = sum(e["steps"] for e in log)
    best = min(e["val"]["near_mae"] for e in log if "near_mae" in e["val"]) * 1e3
    cells = [label(run), str(steps), f"{log[-1]['seconds'] / 60:.1f}", f"{best:.2f}"]
    if (run / "eval.json").exists():
        report = json.loads((run / "eval.json").read_text())
        sign = report.get("sign_accuracy_by_distance", {}).get("3-10mm")
        cells += [f"{report['near']['mae_mm']:.2f}", "" if sign is None else f"{sign * 100:.1f} %"]
    else:
        cells += ["", ""]
    return "| " + " | ".join(cells) + " |"


def plot(runs: list[Path], png: Path) -> None:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from redsdf.atomic import atomic_path

    fig = Figure(figsize=(7, 4.5))
    FigureCanvasAgg(fig)
    axis = fig.subplots()
    for run in runs:
        log = [e for e in json.loads((run / "training_log.json").read_text()) if "near_mae" in e["val"]]
        axis.plot([e["seconds"] / 60 for e in log], [e["val"]["near_mae"] * 1e3 for e in log], marker=".",
                  label=label(run))
    axis.set_xlabel("training wall-clock time (min, one thread)")
    axis.set_ylabel("validation MAE within 3 cm (mm)")
    axis.set_yscale("log")
    axis.grid(alpha=0.3, which="both")
    axis.legend(fontsize=8)
    fig.tight_layout()
    with atomic_path(png) as tmp:
        fig.savefig(tmp, format="png", dpi=110)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", type=Path)
    parser.add_argument("--out", type=Path, help="PNG of the curves")
    args = parser.parse_args()
    runs = [run for path in args.runs for run in runs_in(path)]
    if not runs:
        raise SystemExit(f"error: no training_log.json under {', '.join(map(str, args.runs))}")
    print("| run | steps | minutes | best validation MAE < 3 cm (mm) | evaluated MAE < 3 cm (mm) | sign 3-10 mm |")
    print("|---|---|---|---|---|---|")
    for run in runs:
        print(row(run))
    if args.out:
        plot(runs, args.out)
        print(f"curves in {args.out}")


if __name__ == "__main__":
    main()
