"""The per-link kind of model end to end: each rigid group's static data and network, composed into a LinkField,
evaluated on held-out configurations like the single network (``fit_articulated``)."""

from __future__ import annotations

import json
import os
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np

from redsdf.atomic import write_text
from redsdf.dataset import SurfaceDataConfig
from redsdf.evaluate import EvalConfig, evaluate_configurations
from redsdf.fit import dataset_for, held_out_configurations, record_evaluation, timed
from redsdf.model.links import CompositionConfig, from_networks
from redsdf.model.redsdf import ReDSDFConfig
from redsdf.train import TrainConfig, train


@dataclass
class LinkFitConfig:
    """``fit urdf --kind links``: data and training per rigid group, the composition, the held-out evaluation."""

    data: SurfaceDataConfig = field(default_factory=lambda: SurfaceDataConfig(surface_points=30_000))  # per group
    train: TrainConfig = field(default_factory=lambda: TrainConfig(
        steps_per_epoch=100, batch_size=2048, patience=10**6, model=ReDSDFConfig(hidden=128)))  # per group. The
    # 128-wide network learned the table best in 5 minutes (docs/training.md), and a group gets a few minutes.
    # No early stopping: the cosine schedule runs to its end in the time given (with patience 15 the validation
    # noise at a high learning rate stopped TIAGo++'s base after 39 of 425 planned epochs, at 5.9 mm)
    composition: CompositionConfig = field(default_factory=CompositionConfig)
    eval: EvalConfig = field(default_factory=lambda: replace(EvalConfig(), chamfer_resolution=0))
    eval_configs: int = 200  # the same held-out configurations as ``fit_articulated`` (held_out_configurations)
    train_minutes: float | None = None  # for all groups together, shared by the square root of their areas
    picture_resolution: int = 200
    mesh_resolution: int = 96


def link_budget(name: str) -> LinkFitConfig:
    """The named budgets of ``articulated_budget`` for the per-link kind, with the same evaluation sizes."""
    from redsdf.fit import articulated_budget

    reference = articulated_budget(name)
    presets = {
        "tiny": LinkFitConfig(SurfaceDataConfig(surface_points=1_000),
                              TrainConfig(epochs=2, steps_per_epoch=3, batch_size=256, val_rows=1_000,
                                          model=ReDSDFConfig(hidden=32)), picture_resolution=40, mesh_resolution=32),
        "minute": LinkFitConfig(SurfaceDataConfig(surface_points=5_000),
                                TrainConfig(steps_per_epoch=50, batch_size=1024, val_rows=5_000,
                                            model=ReDSDFConfig(hidden=64)), picture_resolution=120,
                                mesh_resolution=64),
        "default": LinkFitConfig(),
        "hour": LinkFitConfig(SurfaceDataConfig(surface_points=60_000)),
    }
    if name not in presets:
        raise ValueError(f"unknown budget '{name}'; known: {', '.join(presets)}")
    return replace(presets[name], eval=reference.eval, eval_configs=reference.eval_configs,
                   train_minutes=reference.train_minutes)


def minutes_per_group(areas: list[float], minutes: float) -> list[float]:
    """``minutes`` shared by the square root of each group's surface area (m^2): a large base needs more steps
    than a small wrist link, but not in proportion to its area."""
    weights = np.sqrt(np.asarray(areas, dtype=np.float64))
    return (minutes * weights / weights.sum()).tolist()


def fit_links(body, out: str | os.PathLike, config: LinkFitConfig | None = None) -> dict:
    """Fit one static ReDSDF per rigid group of ``body`` (an ArticulatedBody), compose them into a LinkField and
    evaluate it on held-out configurations.

    Writes into ``out``: groups/FRAME/ (each group's data, model and training log), model.safetensors +
    model.json (the composed model), eval.json + eval.md, pictures/ and fit_config.json. Rerunning resumes:
    finished groups are kept, an interrupted one continues.
    """
    from tqdm.auto import tqdm

    config = config or link_budget("default")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    write_text(out / "fit_config.json", json.dumps(asdict(config), indent=1))
    groups = body.rigid_groups()
    shares = [None] * len(groups)
    if config.train_minutes is not None:
        shares = minutes_per_group([sum(p.area for p in g.body.parts) for g in groups], config.train_minutes)
    nets = []
    bar = tqdm(groups, desc="link groups", unit="group", disable=not config.train.progress)
    for group, minutes in zip(bar, shares):
        bar.set_postfix(group=group.frame)
        folder = out / "groups" / group.frame
        dataset = dataset_for(group.body, folder / "data", config.data, group.body)
        train_config = config.train if minutes is None else timed(config.train, dataset, minutes, folder)
        nets.append(train(dataset, folder, replace(train_config, progress=False)).net)
    return compose_and_evaluate(body, out, config, nets, shares)


def hull_vertices(body) -> np.ndarray:
    """(K, 3) vertices of the convex hull of all of ``body``'s parts, metres: a group's answer beyond its data."""
    import trimesh

    return np.asarray(trimesh.convex.convex_hull(body.vertices).vertices, dtype=np.float32)


def group_networks(body, out: str | os.PathLike) -> list:
    """The trained network of each rigid group of ``body`` in ``out``/groups/FRAME (``fit_links``' layout, or
    networks trained elsewhere and copied there), in ``rigid_groups`` order."""
    from redsdf.model import checkpoint

    return [checkpoint.load(Path(out) / "groups" / g.frame, body=g.body.name).net for g in body.rigid_groups()]


def compose_and_evaluate(body, out: str | os.PathLike, config: LinkFitConfig, nets: list,
                         minutes: list[float | None] | None = None) -> dict:
    """Compose the groups' networks into a LinkField, save it in ``out``, evaluate it on the held-out
    configurations (eval.json, eval.md, the safety margin in model.json) and draw its pictures."""
    from redsdf.pictures import write_pictures

    out = Path(out)
    groups = body.rigid_groups()
    minutes = minutes or [None] * len(groups)
    metadata = {"body": body.describe(), "joint_units": body.joint_units,
                "training": {"groups": [{"frame": g.frame, "links": list(g.links), "minutes": m}
                                        for g, m in zip(groups, minutes)], "config": asdict(config.train)}}
    model = from_networks(body.chain, nets, [g.frame for g in groups], body.base, body.centre, body.radius,
                          body.name, config.composition, metadata, anchors=[hull_vertices(g.body) for g in groups],
                          reaches=[config.data.far_outer * g.body.radius for g in groups])
    model.save(out)
    report = evaluate_configurations(model, body, held_out_configurations(body, config.eval_configs),
                                     config.eval, progress=config.train.progress)
    record_evaluation(model, out, report)
    write_pictures(model, body.posed(body.default_q), out / "pictures", q=body.default_q,
                   resolution=config.picture_resolution, mesh_resolution=config.mesh_resolution)
    return report

