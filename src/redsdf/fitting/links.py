"""The per-link kind of model end to end: each rigid group's static data and network, composed into a LinkField,
evaluated on held-out configurations like the single network (``fit_articulated``)."""

from __future__ import annotations

import json
import os
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np

from redsdf.atomic import write_text
from redsdf.data.dataset import SurfaceDataConfig
from redsdf.geometry.bodies import piece_boxes
from redsdf.evaluation.evaluate import EvalConfig, evaluate_configurations
from redsdf.fitting.fit import dataset_for, held_out_configurations, record_evaluation, timed
from redsdf.model.links import CompositionConfig, from_networks
from redsdf.model.redsdf import ReDSDFConfig
from redsdf.data.surface import surface_anchors
from redsdf.training.train import TrainConfig, train


@dataclass
class LinkFitConfig:
    """``fit urdf --kind links``: data and training per network, the composition, the held-out evaluation."""

    data: SurfaceDataConfig = field(default_factory=lambda: SurfaceDataConfig(surface_points=30_000))  # per
    # network, at least: a network carrying more surface gets ``points_per_m2`` of it
    train: TrainConfig = field(default_factory=lambda: TrainConfig(
        steps_per_epoch=100, batch_size=2048, patience=10**6, model=ReDSDFConfig(hidden=128)))  # per network. The
    # 128-wide network learned the table best in 5 minutes (docs/training.md), and a network gets a few minutes.
    # No early stopping: the cosine schedule runs to its end in the time given (with patience 15 the validation
    # noise at a high learning rate stopped TIAGo++'s base after 39 of 425 planned epochs, at 5.9 mm)
    composition: CompositionConfig = field(default_factory=CompositionConfig)
    eval: EvalConfig = field(default_factory=lambda: replace(EvalConfig(), chamfer_resolution=0))
    eval_configs: int = 200  # the same held-out configurations as ``fit_articulated`` (held_out_configurations)
    train_steps: int | None = None  # training steps for all networks together: first shared by the square root
    # of each one's area, then ``refine_share`` of them by need (None: each network's own ``train.epochs``)
    train_minutes: float | None = None  # wall-clock instead of steps, shared the same way and planned to fit on
    # this machine (so the model depends on its speed and load)
    max_area: float | None = 0.4  # m^2: a rigid group with more surface is served by several networks, each a
    # cluster of its whole closed pieces by place (``split_by_place``). TIAGo++'s base (3.6 m^2, 51 pieces) in one
    # 128-wide network stayed at 4.2 mm with its training loss equal to its validation loss: too little network
    # for the surface. None: one network per group
    points_per_m2: float = 100_000  # surface points per square metre of a network's surface (about 3 mm apart),
    # so that thin plates on a large group are sampled as densely as a small link
    refine_share: float = 0.3  # of the steps (or minutes), given after the first round to the networks by need: each
    # one's validation error near the surface times its area, the share of the body's near error it carries
    workers: int = 1  # networks trained at a time, one process and one torch thread each
    picture_resolution: int = 200
    mesh_resolution: int = 96


@dataclass(frozen=True)
class LinkNetwork:
    """One network of a per-link model: a cluster of a rigid group's pieces, in the group's frame."""

    frame: str  # the chain link whose frame holds it
    label: str  # its name, and its folder under groups/: the frame, or FRAME.K for one of several clusters
    body: object  # its pieces, a Body in the frame

    @property
    def area(self) -> float:
        return float(sum(p.area for p in self.body.parts))


def link_networks(body, max_area: float | None) -> list[LinkNetwork]:
    """The networks of ``body``'s per-link model, in ``rigid_groups`` order: one per group, or one per cluster of
    its pieces where the group carries more than ``max_area`` m^2."""
    from redsdf.geometry.bodies import split_by_place

    networks = []
    for group in body.rigid_groups():
        clusters = [group.body] if max_area is None else split_by_place(group.body, max_area)
        for k, cluster in enumerate(clusters):
            label = group.frame if len(clusters) == 1 else f"{group.frame}.{k}"
            networks.append(LinkNetwork(group.frame, label, cluster))
    return networks


def link_budget(name: str) -> LinkFitConfig:
    """The named budgets of ``articulated_budget`` for the per-link kind, with the same evaluation sizes, in
    training steps for all networks together (``minute`` 6,000 steps of 64-wide networks; ``default`` 90,000 of
    128-wide ones, about 30 network-minutes here, as a 104,000-step run took 34.7; ``hour`` 165,000)."""
    from redsdf.fitting.fit import articulated_budget

    reference = articulated_budget(name)
    presets = {
        "tiny": LinkFitConfig(SurfaceDataConfig(surface_points=1_000),
                              TrainConfig(epochs=2, steps_per_epoch=3, batch_size=256, val_rows=1_000,
                                          model=ReDSDFConfig(hidden=32)), picture_resolution=40, mesh_resolution=32,
                              points_per_m2=0, refine_share=0.0),
        "minute": LinkFitConfig(SurfaceDataConfig(surface_points=5_000),
                                TrainConfig(steps_per_epoch=50, batch_size=1024, val_rows=5_000,
                                            model=ReDSDFConfig(hidden=64)), picture_resolution=120,
                                mesh_resolution=64, points_per_m2=20_000, train_steps=6_000),
        "default": LinkFitConfig(train_steps=90_000),
        "hour": LinkFitConfig(SurfaceDataConfig(surface_points=60_000), points_per_m2=200_000, train_steps=165_000),
    }
    if name not in presets:
        raise ValueError(f"unknown budget '{name}'; known: {', '.join(presets)}")
    return replace(presets[name], eval=reference.eval, eval_configs=reference.eval_configs)


def share_by_area(areas: list[float], total: float) -> list[float]:
    """``total`` steps (or minutes) shared by the square root of each network's surface area (m^2): a large base
    needs more steps than a small wrist link, but not in proportion to its area."""
    weights = np.sqrt(np.asarray(areas, dtype=np.float64))
    return (total * weights / weights.sum()).tolist()


def share_by_need(scores: list[float], areas: list[float], total: float, least: float) -> list[float]:
    """``total`` steps (or minutes) shared by need: each network's validation error near the surface (metres)
    times its area (m^2); shares under ``least`` are dropped (a fine-tuning run that short changes little) and the
    rest re-shared."""
    need = np.asarray(scores, dtype=np.float64) * np.asarray(areas, dtype=np.float64)
    need = np.where(np.isfinite(need), need, 0.0)
    shares = np.zeros(len(need))
    keep = need > 0
    while keep.any():
        shares = np.where(keep, total * need / need[keep].sum(), 0.0)
        if (shares[keep] >= least).all():
            break
        keep &= shares >= least
    return shares.tolist()


def _fit_network(network: LinkNetwork, folder: str, data_folder: str, data: SurfaceDataConfig,
                 train_config: TrainConfig, share: float | None, unit: str) -> tuple[str, float]:
    """Data (in ``data_folder``) and training (in ``folder``, resumed) of one network for its ``share`` of the
    budget, in ``unit`` ("steps" or "minutes"; None: its config's epochs); (folder, its best validation score)."""
    import torch

    if train_config.threads:
        torch.set_num_threads(train_config.threads)
    folder = Path(folder)
    dataset = dataset_for(network.body, Path(data_folder), data, network.body)
    if share is None:
        config = train_config
    elif unit == "minutes":
        config = timed(train_config, dataset, share, folder)
    else:
        config = replace(train_config, epochs=max(1, round(share / _steps_per_epoch(train_config, dataset))))
    train(dataset, folder, replace(config, progress=False))
    return str(folder), best_score(folder)


def best_score(folder: Path) -> float:
    """The validation score (metres) of the checkpoint in ``folder``."""
    from redsdf.model.checkpoint import read_metadata

    return float(read_metadata(folder)["training"]["best_val_score"])


def fit_links(body, out: str | os.PathLike, config: LinkFitConfig | None = None) -> dict:
    """Fit static ReDSDFs for the rigid groups of ``body`` (an ArticulatedBody), one per group or per cluster of
    a large group's pieces (``link_networks``), compose them into a LinkField and evaluate it on held-out
    configurations.

    Writes into ``out``: groups/LABEL/ (each network's data, model, training log, and refine/ when it was given
    more time by need), model.safetensors + model.json (the composed model), eval.json + eval.md, pictures/ and
    fit_config.json. Rerunning resumes: finished networks are kept, interrupted ones continue.
    """
    from tqdm.auto import tqdm

    from redsdf.parallel import map_unordered

    config = config or link_budget("default")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    write_text(out / "fit_config.json", json.dumps(asdict(config), indent=1))
    networks = link_networks(body, config.max_area)
    areas = [n.area for n in networks]
    total, unit = _budget(config)
    first = [None] * len(networks)
    if total is not None:
        first = share_by_area(areas, total * (1 - config.refine_share))
    train_config = replace(config.train, threads=1) if config.workers > 1 else config.train
    folders = [out / "groups" / n.label for n in networks]
    jobs = [(n, str(f), str(f / "data"), _data_for(n, config), train_config, m, unit)
            for n, f, m in zip(networks, folders, first)]
    bar = tqdm(total=len(jobs), desc="networks", unit="network", disable=not config.train.progress)
    scores = {}
    for folder, score in map_unordered(_fit_network, jobs, workers=config.workers):
        scores[folder] = score
        bar.update()
    bar.close()
    extra = [None] * len(networks)
    if total is not None and config.refine_share > 0:
        least = 0.25 if unit == "minutes" else 10 * (config.train.steps_per_epoch or 100)  # shorter changes little
        extra = share_by_need([scores[str(f)] for f in folders], areas, total * config.refine_share, least)
        refine = replace(train_config, init=None, lr=config.train.lr * 0.3)
        jobs = [(n, str(f / "refine"), str(f / "data"), _data_for(n, config), replace(refine, init=str(f)), m, unit)
                for n, f, m in zip(networks, folders, extra) if m > 0]
        for _ in tqdm(map_unordered(_fit_network, jobs, workers=config.workers), total=len(jobs), desc="refine",
                      unit="network", disable=not config.train.progress):
            pass
    nets = [_best_network(f, n.body.name) for n, f in zip(networks, folders)]
    return compose_and_evaluate(body, out, config, nets,
                                [None if a is None else a + b for a, b in zip(first, [e or 0.0 for e in extra])], unit)


def _budget(config: LinkFitConfig) -> tuple[float | None, str]:
    """All networks' budget and its unit: wall-clock minutes where given, else steps."""
    if config.train_minutes is not None:
        return config.train_minutes, "minutes"
    return config.train_steps, "steps"


def _steps_per_epoch(config: TrainConfig, dataset) -> int:
    """Steps in one epoch of ``config`` on ``dataset`` (the training loop's own rule where none is set)."""
    return config.steps_per_epoch or max(1, int(np.ceil(0.8 * len(dataset) / config.batch_size)))


def _data_for(network: LinkNetwork, config: LinkFitConfig) -> SurfaceDataConfig:
    """The data config of one network: at least ``surface_points``, more on a large surface."""
    points = max(config.data.surface_points, int(round(config.points_per_m2 * network.area)))
    return replace(config.data, surface_points=points)


def _best_network(folder: Path, body_name: str):
    """The network of ``folder``, or of folder/refine where that one validated better."""
    from redsdf.model import checkpoint

    refined = folder / "refine"
    if (refined / "model.json").exists() and best_score(refined) < best_score(folder):
        folder = refined
    return checkpoint.load(folder, body=body_name).net


def hull_vertices(body) -> np.ndarray:
    """(K, 3) vertices of the convex hull of all of ``body``'s parts, metres: a group's answer beyond its data."""
    import trimesh

    return np.asarray(trimesh.convex.convex_hull(body.vertices).vertices, dtype=np.float32)


def group_networks(body, out: str | os.PathLike, max_area: float | None = None) -> list:
    """The trained network of each network of ``body``'s per-link model in ``out``/groups/LABEL (``fit_links``'
    layout, or networks trained elsewhere and copied there), in ``link_networks`` order."""
    return [_best_network(Path(out) / "groups" / n.label, n.body.name) for n in link_networks(body, max_area)]


def compose_and_evaluate(body, out: str | os.PathLike, config: LinkFitConfig, nets: list,
                         shares: list[float | None] | None = None, unit: str = "steps") -> dict:
    """Compose the networks into a LinkField, save it in ``out``, evaluate it on the held-out configurations
    (eval.json, eval.md, the safety margin in model.json) and draw its pictures; ``shares`` are the networks'
    budgets in ``unit`` (steps or minutes), recorded with the model."""
    from redsdf.evaluation.pictures import write_pictures

    out = Path(out)
    networks = link_networks(body, config.max_area)
    shares = shares or [None] * len(networks)
    metadata = {"body": body.describe(), "joint_units": body.joint_units,
                "training": {"groups": [{"frame": n.frame, "label": n.label, "links": list(_links_of(body, n)),
                                         "area_m2": n.area, unit: m} for n, m in zip(networks, shares)],
                             "config": asdict(config.train), "max_area": config.max_area,
                             "points_per_m2": config.points_per_m2, "refine_share": config.refine_share}}
    model = from_networks(body.chain, nets, [n.frame for n in networks], body.base, body.centre, body.radius,
                          body.name, config.composition, metadata, anchors=[hull_vertices(n.body) for n in networks],
                          reaches=[config.data.far_outer * n.body.radius for n in networks],
                          labels=[n.label for n in networks], surfaces=[surface_anchors(n.body) for n in networks],
                          boxes=[piece_boxes(n.body) for n in networks])
    model.save(out)
    report = evaluate_configurations(model, body, held_out_configurations(body, config.eval_configs),
                                     config.eval, progress=config.train.progress)
    record_evaluation(model, out, report)
    write_pictures(model, body.posed(body.default_q), out / "pictures", q=body.default_q,
                   resolution=config.picture_resolution, mesh_resolution=config.mesh_resolution)
    return report


def _links_of(body, network: LinkNetwork) -> tuple[str, ...]:
    """The links of the rigid group that holds ``network``."""
    return next(g.links for g in body.rigid_groups() if g.frame == network.frame)


def with_bounds(model, body):
    """``model`` (a LinkField of ``body``) with each network's piece boxes and surface anchors, the bounds that
    prune its queries, computed from the body: for per-link checkpoints made before the bounds were kept. The
    networks, and so every answer, stay as they were; only fewer networks are asked."""
    from redsdf.model.links import LinkField

    max_area = model.metadata.get("training", {}).get("max_area")
    networks = link_networks(body, max_area)
    labels = [g.label or g.name for g in model.groups]
    if labels != [n.label for n in networks]:
        raise ValueError(f"the model's networks ({', '.join(labels)}) are not those of body '{body.name}'")
    for group, network in zip(model.groups, networks):
        group.surface = _as_tensor(surface_anchors(network.body))
        group.boxes = _as_tensor(piece_boxes(network.body))
    return LinkField(model.chain, model.groups, model._base, model.centre, model.radius, model.body_name,
                     model.config, model.metadata)


def _as_tensor(array: np.ndarray):
    import torch

    return torch.from_numpy(np.ascontiguousarray(array, dtype=np.float32))
