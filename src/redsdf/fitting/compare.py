"""Comparing distance representations on one mesh: ReDSDF, its ablations, DeepSDF and ECoMaNN, each trained
for the same wall-clock time, measured in the same bands and pictured in the paper's figure grid (Fig. 4, 5)."""

from __future__ import annotations

import json
import os
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

from redsdf.atomic import write_text
from redsdf.data.dataset import SurfaceDataConfig
from redsdf.errors import RedsdfError
from redsdf.evaluation.evaluate import EvalConfig, evaluate
from redsdf.fitting.fit import dataset_for, record_evaluation, timed
from redsdf.geometry.bodies import Body, load_body
from redsdf.training.train import TrainConfig, train

# The recipe of the paper and of this project's first models (issue 9 changed every item): blend in metres,
# f the network's output alone, eq. 4's normal terms, data labelled by level with medial-axis rejection.
PAPER_RECIPE = {"model": {"hidden": 512, "blend_units": "metres", "rho_low": 0.5, "rho_high": 1.5,
                          "radial_prior": False},
                "loss": {"normal_loss": "paper", "normal_share": 1.0}, "data": {"labels": "level"}}
# Each method by name: the trainable method, and what differs from its defaults (model, loss, data and training).
VARIANTS: dict[str, tuple[str, dict]] = {
    "redsdf": ("redsdf", {}),
    "redsdf-paper": ("redsdf", PAPER_RECIPE),  # the recipe before issue 9, as one variant
    "redsdf-paper-normals": ("redsdf", {"loss": {"normal_loss": "paper"}}),  # eq. 4's sign-blind normal terms
    "redsdf-level-labels": ("redsdf", {"data": {"labels": "level"}}),  # the paper's labels, rejection
    "redsdf-no-prior": ("redsdf", {"model": {"radial_prior": False}}),  # f without ||x - x_c||
    "redsdf-eikonal": ("redsdf", {"loss": {"eikonal_weight": 0.01}}),  # plus (|grad d| - 1)^2
    "redsdf-all-normals": ("redsdf", {"loss": {"normal_share": 1.0}}),  # the normal term on every row (eq. 4)
    "redsdf-relative": ("redsdf", {"loss": {"distance_floor": 0.01}}),  # error relative to |d| + 1 cm r
    "redsdf-absolute": ("redsdf", {"loss": {"distance_norm": "absolute"}}),  # |error| instead of its square
    "redsdf-absolute-near-rows": ("redsdf", {"loss": {"distance_norm": "absolute"}, "data": {"near_fraction": 0.5}}),
    "redsdf-near-rows": ("redsdf", {"data": {"near_fraction": 0.5}}),  # plus DeepSDF-like rows near the surface
    "redsdf-512": ("redsdf", {"model": {"hidden": 512}}),  # the paper's width (III-A)
    "redsdf-128": ("redsdf", {"model": {"hidden": 128}}),
    "redsdf-batch-1024": ("redsdf", {"train": {"batch_size": 1024}}),
    "redsdf-batch-16384": ("redsdf", {"train": {"batch_size": 16384}}),
    "redsdf-no-blend": ("redsdf", {"model": {"blend": False}}),  # a plain MLP: no sigma, alpha, rho
    "redsdf-no-rho": ("redsdf", {"loss": {"gamma": 0.0}}),  # without the rho regulariser
    "redsdf-no-normals": ("redsdf", {"loss": {"normal_weight": 0.0}}),  # without the normal terms of eq. 4
    "redsdf-no-weights": ("redsdf", {"loss": {"use_point_weights": False}}),  # every row weighs 1
    "deepsdf": ("deepsdf", {}),
    "ecomann": ("ecomann", {}),
}
# The paper's figure grid: one row per method, these columns.
GRID_COLUMNS = (("zero_level.png", "0-level mesh"), ("slice_y.png", "y plane"), ("slice_z.png", "z plane"),
                ("slice_z_zoom.png", "z plane (zoom)"))


@dataclass
class CompareConfig:
    """What ``compare`` trains and how long; every method gets the same budget and evaluation."""

    methods: tuple[str, ...] = ("redsdf", "deepsdf", "ecomann")
    minutes: float = 5.0  # training wall-clock time per method
    data: SurfaceDataConfig = field(default_factory=SurfaceDataConfig)  # shared settings of every method's data
    batch_size: int = 4096
    steps_per_epoch: int = 100
    threads: int | None = None
    seeds: tuple[int, ...] = (0,)  # one training per method and seed (network initialisation and batch order)
    # Lighter than a single fit's evaluation, since it runs once per method; the same points for every method.
    eval: EvalConfig = field(default_factory=lambda: EvalConfig(near_points=50_000, mid_points=25_000,
                                                                far_points=25_000, chamfer_resolution=96))
    picture_resolution: int = 200
    mesh_resolution: int = 96
    progress: bool = True

    def __post_init__(self) -> None:
        unknown = [m for m in self.methods if m not in VARIANTS]
        if unknown or not self.methods:
            raise ValueError(f"unknown methods {unknown or '(none given)'}; known: {', '.join(VARIANTS)}")
        if not self.minutes > 0:
            raise ValueError(f"minutes per method must be positive, got {self.minutes}")
        if not self.seeds:
            raise ValueError("need at least one seed")


def train_config(name: str, config: CompareConfig, seed: int = 0) -> TrainConfig:
    """The training config of method ``name`` under the comparison's shared settings."""
    method, overrides = VARIANTS[name]
    # No early stopping: every method spends its whole time budget.
    base = TrainConfig.for_method(method, batch_size=config.batch_size, steps_per_epoch=config.steps_per_epoch,
                                  threads=config.threads, progress=config.progress, patience=10**9, seed=seed)
    return replace(base, model=replace(base.model, **overrides.get("model", {})),
                   loss=replace(base.loss, **overrides.get("loss", {})), **overrides.get("train", {}))


def compare(source: str | os.PathLike | Body, out: str | os.PathLike, config: CompareConfig | None = None) -> dict:
    """Train and evaluate every method of ``config`` on one static body; write the table and the figure grid.

    Writes into ``out``: one folder per method (model, eval.json, pictures/), data/ (one dataset per
    augmentation), compare.json, compare.md and compare_grid.png. Rerunning resumes what was interrupted.
    Returns {method: evaluation report}.
    """
    config = config or CompareConfig()
    body = source if isinstance(source, Body) else load_body(source)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    write_text(out / "compare_config.json", json.dumps(asdict(config), indent=1))
    reports = {}
    for name in config.methods:
        method, overrides = VARIANTS[name]
        data_config = replace(config.data, augmentation=method, **overrides.get("data", {}))
        data_name = method + "".join(f"-{k}-{v}" for k, v in sorted(overrides.get("data", {}).items()))
        data = dataset_for(body, out / "data" / data_name, data_config, None if isinstance(source, Body) else str(source))
        runs = []
        for seed in config.seeds:
            method_out = out / name if len(config.seeds) == 1 else out / name / f"seed-{seed}"
            # The same wall-clock time for every method: the schedule is planned for a little more than the
            # budget, so that the time stop, which holds to the step, ends every training rather than the plan.
            planned = timed(train_config(name, config, seed), data, config.minutes * 1.25, method_out)
            model = train(data, method_out, replace(planned, max_minutes=config.minutes))
            runs.append(evaluate(model, body, config=config.eval))
            record_evaluation(model, method_out, runs[-1])
            if seed == config.seeds[0]:
                method_pictures(model, body, out / name / "pictures", config)
        reports[name] = runs[0] if len(runs) == 1 else {**runs[0], "seeds": runs}
    write_text(out / "compare.json", json.dumps(reports, indent=1))
    write_text(out / "compare.md", format_table(reports))
    figure_grid(out, config.methods, out / "compare_grid.png")
    return reports


def method_pictures(model, body: Body, out_dir: Path, config: CompareConfig) -> None:
    """The grid's four pictures of one method; a method without a 0-level set gets no mesh picture."""
    from redsdf.evaluation.level_sets import level_set_mesh, save_mesh_ply
    from redsdf.evaluation.pictures import render_mesh, slice_image, zoom_point

    out_dir.mkdir(parents=True, exist_ok=True)
    centre, radius = body.centre, body.radius
    for axis, index in (("y", 1), ("z", 2)):
        slice_image(model, out_dir / f"slice_{axis}.png", centre, radius, axis=axis, offset=float(centre[index]),
                    resolution=config.picture_resolution, body=body, title=f"{axis} plane")
    point = zoom_point(body)
    slice_image(model, out_dir / "slice_z_zoom.png", point, radius, axis="z", offset=float(point[2]),
                half_extent=0.1 * radius, resolution=config.picture_resolution, body=body, title="z plane (zoom)")
    try:
        mesh = level_set_mesh(model, centre, radius, level=0.0, resolution=config.mesh_resolution)
    except RedsdfError:
        return  # the grid shows this cell as "no 0-level set"
    save_mesh_ply(mesh, out_dir / "zero_level.ply")
    render_mesh(mesh, out_dir / "zero_level.png", title="0-level mesh")


# The table's columns: a heading and how to read the value from a report.
TABLE_COLUMNS = (
    ("MAE < 3 cm (mm)", lambda r: r["near"]["mae_mm"], "{:.2f}"),
    ("sign 3-10 mm", lambda r: r["sign_accuracy_by_distance"]["3-10mm"] * 100, "{:.1f} %"),
    ("dangerous misses", lambda r: r["dangerous_misses"]["share"] * 100, "{:.2f} %"),
    ("mean abs grad d < 3 cm", lambda r: r["near"]["gradient_norm_mean"], "{:.3f}"),
    ("MAE 3-30 cm (mm)", lambda r: r["mid"]["mae_mm"], "{:.2f}"),
    ("relative 1-3 r", lambda r: r["far_1_3r"]["relative_error"] * 100, "{:.2f} %"),
    ("relative 3-5 r", lambda r: r["far_3_5r"]["relative_error"] * 100, "{:.2f} %"),
    ("relative > 5 r", lambda r: r["far_over_5r"]["relative_error"] * 100, "{:.2f} %"),
    ("Chamfer (mm)", lambda r: r.get("chamfer_mm"), "{:.2f}"),
)


def format_table(reports: dict) -> str:
    """Markdown: one row per method, the evaluation bands of ``redsdf.evaluation.evaluate`` as columns; with several
    seeds each cell is the mean +- the standard deviation over them."""
    import numpy as np

    lines = ["| method | seeds | " + " | ".join(c[0] for c in TABLE_COLUMNS) + " |",
             "|---|---|" + "---|" * len(TABLE_COLUMNS)]
    for name, report in reports.items():
        runs = report.get("seeds", [report])
        cells = []
        for _, read, style in TABLE_COLUMNS:
            values = [read(r) for r in runs]
            values = [v for v in values if v is not None]
            if not values:
                cells.append("none")
            elif len(values) == 1:
                cells.append(style.format(values[0]))
            else:
                cells.append(style.format(np.mean(values)).replace(" %", "") + " +- "
                             + style.format(np.std(values, ddof=1)))
        lines.append(f"| {name} | {len(runs)} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def figure_grid(out: Path, methods: tuple[str, ...], png: Path,
                columns: tuple[tuple[str, str], ...] = GRID_COLUMNS) -> Path:
    """One row per method, ``columns`` (file, title) across, from the pictures in ``out``/METHOD/pictures."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.image import imread

    from redsdf.atomic import atomic_path

    fig = Figure(figsize=(4 * len(columns), 3.6 * len(methods)))
    FigureCanvasAgg(fig)
    axes = fig.subplots(len(methods), len(columns), squeeze=False)
    for row, name in enumerate(methods):
        for col, (file, title) in enumerate(columns):
            ax = axes[row][col]
            ax.set_axis_off()
            picture = out / name / "pictures" / file
            if picture.exists():
                ax.imshow(imread(picture))
            else:
                ax.text(0.5, 0.5, "no 0-level set", ha="center", va="center", fontsize=14)
            if row == 0:
                ax.set_title(title, fontsize=14)
        axes[row][0].text(-0.05, 0.5, name, transform=axes[row][0].transAxes, rotation=90, ha="right",
                          va="center", fontsize=14)
    fig.tight_layout()
    with atomic_path(png) as tmp:
        fig.savefig(tmp, format="png", dpi=100)
    return png
