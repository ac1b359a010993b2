"""How good a learned field is: errors against exact ground truth in bands of true distance, at every scale."""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass

import numpy as np

from redsdf.errors import CheckpointError, RedsdfError
from redsdf.geometry.bodies import Body, load_body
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
    beyond_points: int | None = None  # from far_factor to beyond_factor radii, uniform in log distance (None:
    # half of far_points)
    beyond_factor: float = 50.0
    sign_edges: tuple[float, ...] = (0.003, 0.01, 0.03)  # metres: sign accuracy per band of |d| between edges
    radial_edges: tuple[float, ...] = (1.0, 3.0, 5.0)  # bounding radii: far sub-bands by ||x - x_c|| / r
    inside_depth: float = 0.005  # metres: a point truly inside by more than this called outside is a dangerous miss
    margin_within: float = 0.10  # metres: the safety margin holds for points this close to the surface...
    margin_quantile: float = 0.999  # ... for this share of them (issue 10)
    chamfer_resolution: int = 128  # marching-cubes grid for the learned 0-level set; 0 skips Chamfer
    chamfer_points: int = 30_000
    seed: int = 1  # differs from the data seed, so the query points are not training points

    def to_dict(self) -> dict:
        return asdict(self)


def query_points(body: Body, config: EvalConfig) -> np.ndarray:
    """(N, 3) metres: points near the surface, at mid range, uniformly in the far ball, and beyond it."""
    from redsdf.data.surface import sample_dense

    rng = np.random.default_rng(config.seed)

    def around_surface(count: int, spread: float) -> np.ndarray:
        points, _ = sample_dense(body, count, seed=int(rng.integers(2**31)))
        return _jitter(rng, points, spread)

    far = _ball(rng, body.centre, config.far_factor * body.radius, config.far_points)
    beyond = _shell(rng, body.centre, config.far_factor * body.radius, config.beyond_factor * body.radius,
                    _beyond_count(config))
    return np.concatenate([around_surface(config.near_points, config.near),
                           around_surface(config.mid_points, config.mid), far, beyond])


def _jitter(rng: np.random.Generator, points: np.ndarray, spread: float) -> np.ndarray:
    """Each point moved in a random direction by a distance uniform in [0, spread] metres."""
    direction = rng.normal(size=points.shape)
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    return points + direction * rng.uniform(0, spread, size=(len(points), 1))


def _band(error: np.ndarray, true: np.ndarray, cosine: np.ndarray) -> dict:
    if len(error) == 0:
        return {"points": 0}
    angle = np.degrees(np.arccos(np.clip(cosine, -1, 1)))
    return {"points": int(len(error)), "mae_mm": float(np.abs(error).mean() * 1e3),
            "rmse_mm": float(np.sqrt((error ** 2).mean()) * 1e3), "p99_mm": float(np.quantile(np.abs(error), 0.99) * 1e3),
            "gradient_angle_mean_deg": float(angle.mean()), "gradient_angle_median_deg": float(np.median(angle)),
            "relative_error": float((np.abs(error) / np.maximum(np.abs(true), 1e-9)).mean())}


def compare(predicted: tuple[np.ndarray, np.ndarray], truth: tuple[np.ndarray, np.ndarray],
            config: EvalConfig, radial: np.ndarray | None = None) -> dict:
    """Error statistics of predicted (distance (N,), gradient (N, 3)) against the truth, per band.

    ``radial`` (N,) is ||x - x_c|| / r, the distance from the body's centre in bounding radii; with it the far
    points are also split into the sub-bands of ``config.radial_edges`` (and beyond the last edge).
    Bands: near (|d| < near), mid, far (|d| >= mid); sign accuracy per band of |d| (``sign_edges``); dangerous
    misses: the share of points truly inside by more than ``inside_depth`` that the field calls outside; mean
    |grad d| near the surface.
    """
    d, g = predicted
    d_true, g_true = truth
    error = d - d_true
    g_norm = np.linalg.norm(g, axis=1)
    g_unit = g / np.maximum(g_norm[:, None], 1e-12)
    cosine = (g_unit * g_true).sum(axis=1)
    magnitude = np.abs(d_true)
    bands = {"near": magnitude < config.near, "mid": (magnitude >= config.near) & (magnitude < config.mid),
             "far": magnitude >= config.mid}
    if radial is not None:
        edges = list(config.radial_edges) + [np.inf]
        for low, high in zip(edges[:-1], edges[1:]):
            name = f"far_{low:g}_{high:g}r" if np.isfinite(high) else f"far_over_{low:g}r"
            bands[name] = (radial >= low) & (radial < high)
    report = {name: _band(error[m], d_true[m], cosine[m]) for name, m in bands.items()}
    for name in ("near", "mid"):  # a relative error near the surface divides by almost nothing
        report[name].pop("relative_error", None)
    near = bands["near"]
    report["near"]["sign_accuracy"] = float((np.sign(d[near]) == np.sign(d_true[near])).mean()) if near.any() else None
    report["near"]["gradient_norm_mean"] = float(g_norm[near].mean()) if near.any() else None
    sign = {}
    edges = [0.0, *config.sign_edges]
    for low, high in zip(edges[:-1], edges[1:]):
        m = (magnitude >= low) & (magnitude < high)
        sign[f"{low * 1e3:g}-{high * 1e3:g}mm"] = float((np.sign(d[m]) == np.sign(d_true[m])).mean()) if m.any() else None
    report["sign_accuracy_by_distance"] = sign
    deep = d_true < -config.inside_depth
    report["dangerous_misses"] = {"inside_points": int(deep.sum()),
                                  "share": float((d[deep] > 0).mean()) if deep.any() else None}
    report["all"] = _band(error, d_true, cosine)
    report["all"].pop("relative_error", None)
    report["safety_margin"] = safety_margin(d, d_true, config.margin_within, config.margin_quantile)
    return report


def safety_margin(predicted: np.ndarray, true: np.ndarray, within: float = 0.10, quantile: float = 0.999) -> dict:
    """The margin delta (metres, >= 0) such that true >= predicted - delta for ``quantile`` of the points whose
    true distance is under ``within`` metres in magnitude: the ``quantile`` of predicted - true there.

    A controller that reads d - delta (``Field.distance(..., conservative=True)``) then errs on the far side of
    the truth, towards caution, for all but 1 - quantile of the points near the body.
    """
    near = np.abs(true) < within
    if not near.any():
        return {"metres": None, "points": 0, "within_m": within, "quantile": quantile}
    over = predicted[near] - true[near]  # > 0 where the field says farther than the truth: the dangerous side
    return {"metres": float(max(0.0, np.quantile(over, quantile))), "points": int(near.sum()), "within_m": within,
            "quantile": quantile}


def blend_report(field: Field, body: Body, q=None, count: int = 2000, seed: int = 1) -> dict | None:
    """The blend weight s of eq. 2 (the share of ||x - x_c|| in d): min, median and max on the surface and at 1,
    5 and 20 bounding radii from x_c. None for a field without the blend (a baseline, the exact distance)."""
    import torch

    from redsdf.data.surface import sample_dense

    net = getattr(field, "net", None)
    if net is None or not hasattr(net, "blend_weight") or not net.config.blend:
        return None
    rng = np.random.default_rng(seed)
    surface, _ = sample_dense(body, count, seed=seed)
    direction = rng.normal(size=(count, 3))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    places = {"surface": surface, **{f"{k:g}r": body.centre + direction * k * body.radius for k in (1.0, 5.0, 20.0)}}
    q_one = np.zeros(net.dof) if q is None else np.asarray(q, dtype=np.float64)
    report = {}
    for name, x in places.items():
        q_rows = torch.as_tensor(np.tile(q_one, (len(x), 1)), dtype=torch.float32)
        s = net.blend_weight(torch.as_tensor(x, dtype=torch.float32), q_rows).numpy()
        report[name] = {"min": float(s.min()), "median": float(np.median(s)), "max": float(s.max())}
    return report


def chamfer_mm(field: Field, body: Body, q=None, resolution: int = 128, count: int = 30_000, seed: int = 1) -> float:
    """Symmetric Chamfer distance (mean of both directions, mm) between the field's 0-level set and the body."""
    import trimesh

    from redsdf.evaluation.level_sets import level_set_mesh
    from redsdf.data.surface import sample_dense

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
    radial = np.linalg.norm(x - body.centre, axis=1) / body.radius
    report = {"body": body.name, "config": config.to_dict(), **compare(predicted, truth, config, radial)}
    blend = blend_report(field, body, q)
    if blend is not None:
        report["blend"] = blend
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

    from redsdf.data.surface import sample_posed

    config = config or EvalConfig()
    configs = body.check_q(configs)
    per = {band: max(1, getattr(config, f"{band}_points") // len(configs)) for band in ("near", "mid", "far")}
    per["beyond"] = _beyond_count(config) // len(configs)
    rng = np.random.default_rng(config.seed)
    predicted, truth, near_mae, radial = [], [], [], []
    for q in tqdm(configs, desc="evaluate", unit="config", disable=not progress):
        parts = []
        for band, spread in (("near", config.near), ("mid", config.mid)):
            points, _ = sample_posed(body, q, per[band], seed=int(rng.integers(2**31)))
            parts.append(_jitter(rng, points, spread))
        parts.append(_ball(rng, body.centre, config.far_factor * body.radius, per["far"]))
        parts.append(_shell(rng, body.centre, config.far_factor * body.radius, config.beyond_factor * body.radius,
                            per["beyond"]))
        x = np.concatenate(parts)
        radial.append(np.linalg.norm(x - body.centre, axis=1) / body.radius)
        truth.append(body.exact(x, q))
        predicted.append(field.distance(x, q))
        error = np.abs(predicted[-1][0] - truth[-1][0])[np.abs(truth[-1][0]) < config.near]
        near_mae.append(float(error.mean() * 1e3) if len(error) else float("nan"))
    stack = lambda pairs: (np.concatenate([p[0] for p in pairs]), np.concatenate([p[1] for p in pairs]))
    report = {"body": body.name, "config": config.to_dict(),
              **compare(stack(predicted), stack(truth), config, np.concatenate(radial))}
    near_mae = np.array(near_mae)
    worst = int(np.nanargmax(near_mae))
    report["configurations"] = {
        "count": int(len(configs)), "near_mae_mm_median": float(np.nanmedian(near_mae)),
        "near_mae_mm_p90": float(np.nanquantile(near_mae, 0.9)), "near_mae_mm_worst": float(near_mae[worst]),
        "worst_index": worst, "worst_q": configs[worst].tolist(), "joint_names": list(body.joint_names)}
    return report


def _beyond_count(config: EvalConfig) -> int:
    return config.beyond_points if config.beyond_points is not None else config.far_points // 2


def _shell(rng: np.random.Generator, centre: np.ndarray, inner: float, outer: float, count: int) -> np.ndarray:
    """(count, 3) points between ``inner`` and ``outer`` metres from ``centre``, uniform in log distance."""
    direction = rng.normal(size=(count, 3))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    radius = np.exp(rng.uniform(np.log(inner), np.log(outer), size=(count, 1)))
    return centre + direction * radius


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
              "far": f"over {report['config']['mid'] * 100:g} cm"}
    labels.update({band: _radial_label(band) for band in report if band.startswith("far_")})
    labels["all"] = "all"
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
    near = report["near"]
    if near.get("sign_accuracy") is not None:
        by = report.get("sign_accuracy_by_distance", {})
        split = ", ".join(f"{k}: {_percent(v)}" for k, v in by.items())
        lines.append(f"Sign accuracy within {report['config']['near'] * 100:g} cm: {near['sign_accuracy'] * 100:.2f} %"
                     + (f" (by |d|: {split})" if split else ""))
    if near.get("gradient_norm_mean") is not None:
        lines.append(f"Mean |grad d| within {report['config']['near'] * 100:g} cm: {near['gradient_norm_mean']:.3f}")
    misses = report.get("dangerous_misses", {})
    if misses.get("share") is not None:
        lines.append(f"Dangerous misses (truly inside by more than {report['config']['inside_depth'] * 1e3:g} mm, "
                     f"called outside): {misses['share'] * 100:.2f} % of {misses['inside_points']} points")
    margin = report.get("safety_margin", {})
    if margin.get("metres") is not None:
        lines.append(f"Safety margin: the true distance is at least the field's minus {margin['metres'] * 1e3:.2f} mm "
                     f"for {margin['quantile'] * 100:g} % of {margin['points']} points within "
                     f"{margin['within_m'] * 100:g} cm of the surface")
    if "blend" in report:
        cells = "; ".join(f"{k} {v['min']:.3g} / {v['median']:.3g} / {v['max']:.3g}" for k, v in report["blend"].items())
        lines.append(f"Blend weight s (min / median / max): {cells}")
    if report.get("chamfer_mm") is None and "chamfer_note" in report:
        lines.append(f"Chamfer distance: none ({report['chamfer_note']})")
    elif "chamfer_mm" in report:
        lines.append(f"Chamfer distance, learned 0-level set to mesh: {report['chamfer_mm']:.2f} mm")
    return "\n".join(lines) + "\n"


def _radial_label(band: str) -> str:
    """``far_1_3r`` -> ``1 to 3 r``, ``far_over_5r`` -> ``over 5 r`` (the sub-band names of ``compare``)."""
    words = band[len("far_"):-1].split("_")
    return (f"over {words[1]} r" if words[0] == "over" else f"{words[0]} to {words[1]} r") + " from x_c"


def _percent(value: float | None) -> str:
    return "" if value is None else f"{value * 100:.2f} %"


def write_report(report: dict, json_path, markdown_path=None) -> None:
    """Write the report as JSON and (optionally) markdown, atomically."""
    from redsdf.atomic import write_text

    write_text(json_path, json.dumps(report, indent=1))
    if markdown_path is not None:
        write_text(markdown_path, format_report(report))


def body_for(model, mesh: str | None = None):
    """The body a checkpoint was trained on: an articulated one rebuilt from its recorded spec, a static one from
    ``mesh`` or the mesh it records; CheckpointError when neither is known."""
    recorded = model.metadata.get("body", {})
    if mesh is None and recorded.get("kind") in ("urdf", "smpl"):
        from redsdf.geometry.articulated import body_from_spec

        return body_from_spec({**recorded["spec"], "kind": recorded["kind"]})
    source = mesh or recorded.get("source")
    if not source:
        raise CheckpointError("the checkpoint does not record its mesh; pass --mesh MESH")
    return load_body(source)


def check_body(model: Field, body: Body, force: bool = False) -> None:
    """Refuse to evaluate a checkpoint against a body it was not trained on (unless forced)."""
    trained = model.metadata.get("body", {})
    if not force and trained.get("fingerprint") not in (None, body.fingerprint):
        raise CheckpointError(f"checkpoint models body '{trained.get('name')}' (geometry {trained.get('fingerprint')}), "
                              f"not '{body.name}' (geometry {body.fingerprint}); pass --force to evaluate anyway")
    if model.dof != body.dof:
        raise CheckpointError(f"checkpoint takes {model.dof} joint values, body '{body.name}' has {body.dof}")
