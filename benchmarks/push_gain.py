"""Where a reactive command shakes: the pushes' gain per control period against the command's jumps, for the
traced episodes of a run (its first seed).

    python benchmarks/push_gain.py runs/hri28 [runs/other ...] --methods redsdf-task redsdf-task+implicit \
        --out docs/hri_push_gain.png [--window 20 26] [--labels "explicit" "implicit"]

Several folders are read as one (runs of the same seeds at other settings): a method comes from the first folder
holding it, or from the K-th (counted from 1) as METHOD@K; ``--labels`` names the lines (default: the methods).

For each method, over time: the smallest distance any point of interest read (metres), the largest eigenvalue of
dt H (``ControlStep.stiffness``: the pushes' joint-space stiffness times the period; above 1 the paper's explicit
step overshoots, the distance alternating about its rest, above 2 the alternation grows) and the squared joint acceleration of the command (the authors'
smoothness before its mean). Needs episodes run since the gain is traced (``push_gain`` in the trace).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from redsdf.atomic import atomic_path
from redsdf.experiments.runner import episodes_of
from redsdf.experiments.store import read_episodes


def traced(folders: list[Path], methods: list[str]) -> dict[str, dict]:
    """The traced record of each method (its first seed's; METHOD@K from the K-th folder), SystemExit naming what
    is missing."""
    held = [read_episodes(folder) for folder in folders]
    found = {}
    for method in methods:
        records = [r for _, r in sorted(episodes_of(method, held).items()) if "trace" in r]
        if not records or "push_gain" not in records[0]["trace"]:
            raise SystemExit(f"{', '.join(map(str, folders))}: no traced episode with the push gain of {method}")
        found[method] = records[0]
    return found


def plot(records: dict[str, dict], path: Path, window: tuple[float, float] | None = None,
         labels: list[str] | None = None) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axes = plt.subplots(3, 1, figsize=(9, 6.5), sharex=True)
    for record, label in zip(records.values(), labels or list(records)):
        trace = record["trace"]
        t = (np.arange(len(trace["nearest_m"])) + 1) * trace["dt"]
        jumps = np.asarray(trace["squared_acceleration"], dtype=float)
        axes[0].plot(t, np.asarray(trace["nearest_m"]) * 100, linewidth=0.8, label=label)
        axes[1].plot(t, trace["push_gain"], linewidth=0.8, label=label)
        axes[2].semilogy(t[1:len(jumps) + 1], np.maximum(jumps, 1e-3), linewidth=0.7,
                         label=f"{label}: smoothness {record['smoothness']:.0f}")
    axes[1].axhline(1.0, color="grey", linestyle=":", linewidth=0.8, label="1: the explicit step overshoots")
    axes[1].axhline(2.0, color="black", linestyle="--", linewidth=0.8, label="2: the explicit step diverges")
    axes[0].set_ylabel("nearest (cm)")
    axes[1].set_ylabel("push gain, dt H")
    axes[2].set_ylabel("|d qdot / dt|^2")
    axes[2].set_xlabel("time (s)")
    seed = next(iter(records.values()))["seed"]
    axes[0].set_title(f"seed {seed}: nearest distance, the pushes' gain per period, the command's jumps", fontsize=9)
    for axis in axes:
        axis.grid(alpha=0.3)
        axis.legend(fontsize=7, loc="upper right")
    if window:
        axes[2].set_xlim(*window)
    figure.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as temporary:
        figure.savefig(temporary, dpi=110, format=path.suffix.lstrip("."))
    plt.close(figure)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folders", type=Path, nargs="+")
    parser.add_argument("--methods", nargs="+", required=True)
    parser.add_argument("--labels", nargs="+", help="one per method (default: the methods)")
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--window", type=float, nargs=2, metavar=("FROM_S", "TO_S"))
    args = parser.parse_args()
    if args.labels and len(args.labels) != len(args.methods):
        raise SystemExit(f"--labels: one per method ({len(args.methods)}), got {len(args.labels)}")
    records = traced(args.folders, args.methods)
    plot(records, args.out, tuple(args.window) if args.window else None, args.labels)
    for method, record in records.items():
        gain = np.asarray(record["trace"]["push_gain"])
        print(f"{method}: push gain above 1 in {int((gain > 1).sum())} and above 2 in {int((gain > 2).sum())} of "
              f"{len(gain)} steps, at most {gain.max():.2f}; smoothness {record['smoothness']:.1f}")


if __name__ == "__main__":
    main()
