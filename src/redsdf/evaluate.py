"""How good a learned field is: errors against exact ground truth in bands of true distance, at every scale."""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass

import numpy as np

from redsdf.errors import RedsdfError
from redsdf.geometry.bodies import Body
from redsdf.geometry.exact import ExactDistance
from redsdf.model.field import Field


@dataclass
class EvalConfig:
    """Query points and bands. The paper reports no metric (IV-A); these are the project's."""

    near_points: int = 100_000  # within about 3 cm of the surface
    mid_points: int = 50_000  # from 3 cm to 30 cm
    far_points: int = 50_000  # uniform in the ball of far_factor bounding radii around x_c
    near: float = 0.03  # band edges of |true distance|, metres
    mid: float = 0.30
    far_factor: float = 5.0  # the field is meant to hold at any scale: query out to 5 r
    chamfer_resolution: int = 128  # marching-cubes grid for the learned 0-level set; 0 skips Chamfer
    chamfer_points: int = 30_000
    seed: int = 1  # differs from the data seed, so the query points are not training points

    def to_dict(self) -> dict:
        return asdict(self)


def query_points(body: Body, config: EvalConfig) -> np.ndarray:
    """(N, 3) metres: points near the surface, at mid range, and uniformly in the far ball."""
    from redsdf.surface import sample_dense

    rng = np.random.default_rng(config.seed)

    def around_surface(count: int, spread: float) -> np.ndarray:
        points, _ = sample_dense(body, count, seed=int(rng.integers(2**31)))
        direction = rng.normal(size=points.shape)
        direction /= np.linalg.norm(direction, axis=1, keepdims=True)
        return points + direction * rng.uniform(0, spread, size=(len(points), 1))

    far = _ball(rng, body.centre, config.far_factor * body.radius, config.far_points)
    return np.concatenate([around_surface(config.near_points, config.near),
                           around_surface(config.mid_points, config.mid), far])


def _band(error: np.ndarray, true: np.ndarray, cosine: np.ndarray) -> dict:
    if len(error) == 0:
        return {"points": 0}
    angle = np.degrees(np.arccos(np.clip(cosine, -1, 1)))
    return {"points": int(len(error)), "mae_mm": float(np.abs(error).mean() * 1e3),
            "rmse_mm": float(np.sqrt((error ** 2).mean()) * 1e3), "p99_mm": float(np.quantile(np.abs(error), 0.99) * 1e3),
            "gradient_angle_mean_deg": float(angle.mean()), "gradient_angle_median_deg": float(np.median(angle))}


def compare(predicted: tuple[np.ndarray, np.ndarray], truth: tuple[np.ndarray, np.ndarray],
            config: EvalConfig) -> dict:
    """Error statistics of predicted (distance (N,), gradient (N, 3)) against the truth, per band."""
    d, g = predicted
    d_true, g_true = truth
    error = d - d_true
    g_unit = g / np.maximum(np.linalg.norm(g, axis=1, keepdims=True), 1e-12)
    cosine = (g_unit * g_true).sum(axis=1)
    magnitude = np.abs(d_true)
    bands = {"near": magnitude < config.near, "mid": (magnitude >= config.near) & (magnitude < config.mid),
             "far": magnitude >= config.mid}
    report = {name: _band(error[m], d_true[m], cosine[m]) for name, m in bands.items()}
    far = bands["far"]
    # Relative error only where it means something: far from the surface, where |d| is large.
    report["far"]["relative_error"] = float((np.abs(error[far]) / np.abs(d_true[far])).mean()) if far.any() else None
    near = bands["near"]
    report["near"]["sign_accuracy"] = float((np.sign(d[near]) == np.sign(d_true[near])).mean()) if near.any() else None
    report["all"] = _band(error, d_true, cosine)
    return report


def chamfer_mm(field: Field, body: Body, q=None, resolution: int = 128, count: int = 30_000, seed: int = 1) -> float:
    """Symmetric Chamfer distance (mean of both directions, mm) between the field's 0-level set and the body."""
    import trimesh

    from redsdf.pictures import level_set_mesh
    from redsdf.surface import sample_dense

    learned = level_set_mesh(field, body.centre, body.radius, q=q, level=0.0, resolution=resolution)
    learned_points, _ = trimesh.sample.sample_surface(learned, count, seed=seed)
    true_points, _ = sample_dense(body, count, seed=seed)
    to_body = np.abs(ExactDistance(body)(learned_points)[0])
    to_learned = np.abs(ExactDistance(Body("learned", (learned,)))(true_points)[0])
    return float((to_body.mean() + to_learned.mean()) / 2 * 1e3)


def evaluate(field: Field, body: Body, q=None, config: EvalConfig | None = None) -> dict:
    """Evaluate ``field`` against the exact distance to ``body`` (configuration q) on fresh query points."""
    config = config or EvalConfig()
    x = query_points(body, config)
    truth = ExactDistance(body)(x)
    predicted = field.distance(x, q)
    report = {"body": body.name, "config": config.to_dict(), **compare(predicted, truth, config)}
    if config.chamfer_resolution:
        try:
            report["chamfer_mm"] = chamfer_mm(field, body, q, config.chamfer_resolution, config.chamfer_points,
                                              config.seed)
        except RedsdfError as exc:  # a field whose 0-level set does not cross the grid has no Chamfer distance
            report["chamfer_mm"], report["chamfer_note"] = None, str(exc)
    return report


def evaluate_configurations(field: Field, body, configs: np.ndarray, config: EvalConfig | None = None,
                            progress: bool = False) -> dict:
    """Evaluate ``field`` against the exact distance to an articulated ``body`` in each of ``configs`` (K, dof).

    The band totals of ``config`` are spread evenly over the configurations. The report holds the bands over
    all points, and per configuration the near-band MAE: its median, 90th percentile and worst, with the
    worst configuration itself.
    """
    from tqdm.auto import tqdm

    from redsdf.surface import sample_posed

    config = config or EvalConfig()
    configs = body.check_q(configs)
    per = {band: max(1, getattr(config, f"{band}_points") // len(configs)) for band in ("near", "mid", "far")}
    rng = np.random.default_rng(config.seed)
    predicted, truth, near_mae = [], [], []
    for q in tqdm(configs, desc="evaluate", unit="config", disable=not progress):
        parts = []
        for band, spread in (("near", config.near), ("mid", config.mid)):
            points, _ = sample_posed(body, q, per[band], seed=int(rng.integers(2**31)))
            direction = rng.normal(size=points.shape)
            direction /= np.linalg.norm(direction, axis=1, keepdims=True)
            parts.append(points + direction * rng.uniform(0, spread, size=(len(points), 1)))
        parts.append(_ball(rng, body.centre, config.far_factor * body.radius, per["far"]))
        x = np.concatenate(parts)
        truth.append(body.exact(x, q))
        predicted.append(field.distance(x, q))
        error = np.abs(predicted[-1][0] - truth[-1][0])[np.abs(truth[-1][0]) < config.near]
        near_mae.append(float(error.mean() * 1e3) if len(error) else float("nan"))
    stack = lambda pairs: (np.concatenate([p[0] for p in pairs]), np.concatenate([p[1] for p in pairs]))
    report = {"body": body.name, "config": config.to_dict(), **compare(stack(predicted), stack(truth), config)}
    near_mae = np.array(near_mae)
    worst = int(np.nanargmax(near_mae))
    report["configurations"] = {
        "count": int(len(configs)), "near_mae_mm_median": float(np.nanmedian(near_mae)),
        "near_mae_mm_p90": float(np.nanquantile(near_mae, 0.9)), "near_mae_mm_worst": float(near_mae[worst]),
        "worst_index": worst, "worst_q": configs[worst].tolist(), "joint_names": list(body.joint_names)}
    return report


def _ball(rng: np.random.Generator, centre: np.ndarray, radius: float, count: int) -> np.ndarray:
    """(count, 3) points uniform in the ball of ``radius`` metres around ``centre``."""
    direction = rng.normal(size=(count, 3))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    return centre + direction * radius * rng.uniform(0, 1, size=(count, 1)) ** (1 / 3)


def format_report(report: dict) -> str:
    """The report as a markdown table a person reads."""
    rows = ["| band | points | MAE (mm) | RMSE (mm) | p99 (mm) | relative error | gradient angle mean / median (deg) |",
            "|---|---|---|---|---|---|---|"]
    labels = {"near": f"|d| < {report['config']['near'] * 100:g} cm",
              "mid": f"{report['config']['near'] * 100:g} to {report['config']['mid'] * 100:g} cm",
              "far": f"over {report['config']['mid'] * 100:g} cm", "all": "all"}
    for band, label in labels.items():
        b = report[band]
        if not b.get("points"):
            rows.append(f"| {label} | 0 | | | | | |")
            continue
        rows.append(f"| {label} | {b['points']} | {b['mae_mm']:.2f} | {b['rmse_mm']:.2f} | {b['p99_mm']:.2f} | "
                    f"{_percent(b.get('relative_error'))} | {b['gradient_angle_mean_deg']:.2f} / "
                    f"{b['gradient_angle_median_deg']:.2f} |")
    lines = [f"Body `{report['body']}`", "", *rows, ""]
    if "configurations" in report:
        c = report["configurations"]
        lines += [f"Over {c['count']} configurations, near-band MAE per configuration: median "
                  f"{c['near_mae_mm_median']:.2f} mm, 90th percentile {c['near_mae_mm_p90']:.2f} mm, worst "
                  f"{c['near_mae_mm_worst']:.2f} mm (configuration {c['worst_index']}).", ""]
    if report["near"].get("sign_accuracy") is not None:
        lines.append(f"Sign accuracy within {report['config']['near'] * 100:g} cm: "
                     f"{report['near']['sign_accuracy'] * 100:.2f} %")
    if report.get("chamfer_mm") is None and "chamfer_note" in report:
        lines.append(f"Chamfer distance: none ({report['chamfer_note']})")
    elif "chamfer_mm" in report:
        lines.append(f"Chamfer distance, learned 0-level set to mesh: {report['chamfer_mm']:.2f} mm")
    return "\n".join(lines) + "\n"


def _percent(value: float | None) -> str:
    return "" if value is None else f"{value * 100:.2f} %"


def write_report(report: dict, json_path, markdown_path=None) -> None:
    """Write the report as JSON and (optionally) markdown, atomically."""
    from redsdf.atomic import write_text

    write_text(json_path, json.dumps(report, indent=1))
    if markdown_path is not None:
        write_text(markdown_path, format_report(report))
