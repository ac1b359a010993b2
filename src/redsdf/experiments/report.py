"""What an experiment leaves behind: the per-episode CSV, the table, distributions per method, distances over
time, and a strip of pictures of one episode."""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path

import numpy as np

from redsdf.atomic import atomic_path, write_text

CSV_COLUMNS = ("method", "seed", "success", "collision", "final_error_m", "reach_time_s", "smoothness", "steps",
               "distance_ms", "step_ms", "faults")


def write_csv(records: list[dict], path: Path, columns: tuple[str, ...] = CSV_COLUMNS) -> None:
    """One row per record (an episode, a step), ``columns`` of it, plus the colliding links where records carry
    a collision."""
    buffer = io.StringIO()
    writer = csv.writer(buffer)
    collisions = any("collision_detail" in r for r in records)
    writer.writerow(columns + (("collision_links",) if collisions else ()))
    for r in records:
        links = ["+".join(r["collision_detail"]["links"]) if r.get("collision_detail") else ""] if collisions else []
        writer.writerow([r[c] for c in columns] + links)
    write_text(path, buffer.getvalue())


def _figure(rows: int, columns: int, size: tuple[float, float]):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt, *plt.subplots(rows, columns, figsize=size, squeeze=False)


def plot_distributions(records: list[dict], path: Path) -> None:
    """Per method: final error, reach time and smoothness (collision-free episodes) as box plots."""
    methods = list(dict.fromkeys(r["method"] for r in records))
    plt, figure, axes = _figure(1, 3, (15, 4.2))
    panels = (("final error (cm)", lambda r: 100 * r["final_error_m"], False, records),
              ("reach time (s)", lambda r: r["reach_time_s"], False, records),
              ("smoothness, collision-free (log)", lambda r: max(r["smoothness"], 1e-3), True,
               [r for r in records if not r["collision"]]))
    for axis, (title, value, log, chosen) in zip(axes[0], panels):
        data = [[value(r) for r in chosen if r["method"] == m] or [np.nan] for m in methods]
        axis.boxplot(data, showfliers=True)
        axis.set_xticks(range(1, len(methods) + 1), methods, rotation=35, ha="right", fontsize=8)
        axis.set_title(title)
        if log:
            axis.set_yscale("log")
        axis.grid(alpha=0.3)
    figure.tight_layout()
    _save(plt, figure, path)


def plot_counts(records: list[dict], key: str, label: str, path: Path) -> None:
    """Per method, the share of episodes at each value of an integer metric (targets reached), as bars."""
    methods = list(dict.fromkeys(r["method"] for r in records))
    values = sorted({int(r[key]) for r in records})
    plt, figure, axes = _figure(1, 1, (9, 4))
    axis = axes[0, 0]
    width = 0.8 / max(len(methods), 1)
    for k, method in enumerate(methods):
        mine = [int(r[key]) for r in records if r["method"] == method]
        shares = [100 * mine.count(v) / len(mine) for v in values]
        axis.bar(np.array(values) + (k - (len(methods) - 1) / 2) * width, shares, width, label=method)
    axis.set_xlabel(label)
    axis.set_ylabel("episodes (%)")
    axis.set_xticks(values)
    axis.legend(fontsize=8)
    axis.grid(alpha=0.3, axis="y")
    figure.tight_layout()
    _save(plt, figure, path)


def plot_nearest_distance(traces: dict[str, dict], path: Path, kappa: dict[str, float] | None = None) -> None:
    """The nearest distance read by each controller over one episode's time (traced records by method)."""
    plt, figure, axes = _figure(1, 1, (8, 4))
    axis = axes[0, 0]
    for method, record in traces.items():
        trace = record["trace"]
        t = np.arange(len(trace["nearest_m"])) * trace["dt"]
        nearest = np.asarray(trace["nearest_m"], dtype=float)
        if np.isfinite(nearest).any():
            end = " (collision)" if record["collision"] else ""
            axis.plot(t, 100 * nearest, label=f"{method}{end}")
    axis.axhline(0, color="black", linewidth=0.8)
    axis.set_xlabel("time (s)")
    axis.set_ylabel("nearest distance read (cm)")
    axis.set_title(f"seed {next(iter(traces.values()))['seed']}: the smallest distance any point of interest read")
    axis.legend(fontsize=8)
    axis.grid(alpha=0.3)
    figure.tight_layout()
    _save(plt, figure, path)


def plot_command_jumps(traces: dict[str, dict], path: Path) -> None:
    """Where the command jumps in one episode: each traced method's squared joint acceleration per step (the
    authors' smoothness before its mean), with what happened at the same step marked (a target switch, an
    obstacle crossing kappa, the point nearest an obstacle moving to another link)."""
    plt, figure, axes = _figure(len(traces), 1, (9, 2.4 * len(traces)))
    colours = {"target switch": "tab:green", "kappa": "tab:orange", "nearest link": "tab:purple"}
    for axis, (method, record) in zip(axes[:, 0], traces.items()):
        trace = record["trace"]
        jumps = np.asarray(trace.get("squared_acceleration", []), dtype=float)
        t = (np.arange(len(jumps)) + 1) * trace["dt"]
        axis.semilogy(t, np.maximum(jumps, 1e-6), color="black", linewidth=0.7)
        shown = set()
        for time_s, what in trace.get("events", []):
            kind = next((k for k in colours if k in what), None)
            if kind is None:
                continue
            axis.axvline(time_s, color=colours[kind], alpha=0.35, linewidth=0.8,
                         label=kind if kind not in shown else None)
            shown.add(kind)
        axis.set_ylabel("|d qdot / dt|^2")
        axis.set_title(f"{method}, seed {record['seed']}: smoothness {record['smoothness']:.0f}", fontsize=9)
        axis.grid(alpha=0.3)
        if shown:
            axis.legend(fontsize=7, loc="upper right")
    axes[-1, 0].set_xlabel("time (s)")
    figure.tight_layout()
    _save(plt, figure, path)


def episode_strip(frames: list[tuple[float, np.ndarray, np.ndarray]], path: Path, title: str,
                  colour: str = "tab:blue", size: float = 3) -> None:
    """Pictures of an episode side by side: (time s, RGB image, points (P, 2) in pixels) per frame."""
    width = 3.2 if len(frames) > 1 else 6.4
    plt, figure, axes = _figure(1, len(frames), (width * len(frames), 0.75 * width))
    for axis, (time_s, image, pixels) in zip(axes[0], frames):
        axis.imshow(image)
        inside = (pixels[:, 0] >= 0) & (pixels[:, 0] < image.shape[1]) & (pixels[:, 1] >= 0) & \
            (pixels[:, 1] < image.shape[0])
        axis.scatter(pixels[inside, 0], pixels[inside, 1], color=colour, s=size)
        axis.set_title(f"t = {time_s:.1f} s", fontsize=9)
        axis.set_axis_off()
    figure.suptitle(title, fontsize=10)
    figure.tight_layout()
    _save(plt, figure, path)


def _save(plt, figure, path: Path) -> None:
    with atomic_path(path) as tmp:
        figure.savefig(tmp, dpi=110, format=Path(path).suffix.lstrip("."))
    plt.close(figure)


def write_summary(summary: dict, table: str, out: Path, config: dict) -> None:
    write_text(out / "summary.json", json.dumps({"config": config, "summary": summary}, indent=1))
    write_text(out / "table.md", table)
