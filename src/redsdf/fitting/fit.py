"""From a mesh to an evaluated model with pictures in one call: data, training, evaluation, pictures."""

from __future__ import annotations

import json
import os
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np

from redsdf.atomic import write_text
from redsdf.data.dataset import Dataset, SurfaceDataConfig, build_static
from redsdf.errors import DatasetError
from redsdf.evaluation.evaluate import EvalConfig, evaluate, evaluate_configurations, write_report
from redsdf.data.generate import ArticulatedDataConfig
from redsdf.geometry.bodies import Body, load_body
from redsdf.model import checkpoint
from redsdf.model.field import LearnedField
from redsdf.model.redsdf import ReDSDFConfig
from redsdf.training.train import TrainConfig, train


@dataclass
class FitConfig:
    """Everything ``fit`` does, as one record written next to the model."""

    data: SurfaceDataConfig = field(default_factory=SurfaceDataConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)
    train_minutes: float | None = None  # wall-clock training budget instead of the epochs: planned to fit it on
    # this machine (so the model depends on its speed and load)
    picture_resolution: int = 300
    mesh_resolution: int = 128


def budget(name: str) -> FitConfig:
    """Named budgets, in training steps so that every machine trains the same model: ``tiny`` (6 steps, for
    tests), ``minute`` (3,700 steps of a 128-wide network, 48 s on one core here), ``default`` (12,000 steps of
    the 256-wide network; the shipped table's 11,800 took 19 minutes here) and ``hour`` (24,000 steps, twice that).
    Data, evaluation and pictures come on top. ``train_minutes`` plans the epochs by this machine's speed instead.
    """
    presets = {
        "tiny": FitConfig(SurfaceDataConfig(surface_points=2_000),
                          TrainConfig(epochs=2, steps_per_epoch=3, batch_size=256, val_rows=2_000),
                          EvalConfig(near_points=2_000, mid_points=1_000, far_points=1_000, chamfer_resolution=32,
                                     chamfer_points=2_000), picture_resolution=40, mesh_resolution=32),
        # A minute is about 100 steps of the paper's 512-wide network here, far too few; a 128-wide one takes
        # ten times as many and is the better rough model (docs/fields.md, query speed).
        "minute": FitConfig(SurfaceDataConfig(surface_points=20_000),
                            TrainConfig(epochs=74, steps_per_epoch=50, batch_size=2048, val_rows=10_000,
                                        model=ReDSDFConfig(hidden=128)),
                            EvalConfig(near_points=30_000, mid_points=15_000, far_points=15_000,
                                       chamfer_resolution=64, chamfer_points=10_000),
                            picture_resolution=150, mesh_resolution=64),
        "default": FitConfig(SurfaceDataConfig(surface_points=100_000), TrainConfig(epochs=60, steps_per_epoch=200)),
        "hour": FitConfig(SurfaceDataConfig(surface_points=200_000), TrainConfig(epochs=60, steps_per_epoch=400)),
    }
    if name not in presets:
        raise ValueError(f"unknown budget '{name}'; known: {', '.join(presets)}")
    return presets[name]


def plan_epochs(dataset: Dataset, config: TrainConfig, minutes: float) -> int:
    """Epochs that fit in ``minutes`` on this machine, timed on a few steps of a scratch network.

    The plan is recorded in the model's config, so ``redsdf train`` with those epochs reproduces the run
    on any machine; only the planning depends on this machine's speed.
    """
    import torch

    from redsdf.training.train import METHODS, batch_tensors, bind_loss, new_model

    if config.threads:
        torch.set_num_threads(config.threads)  # time the steps with the threads the training will use
    net = new_model(dataset, config.model).net.to(config.device).train()
    loss_fn, loss_config = METHODS[config.method].loss_fn, bind_loss(config.loss, net)
    optimiser = torch.optim.Adam(net.parameters(), lr=config.lr)
    rng = np.random.default_rng(0)
    times = []
    for _ in range(8):  # whole steps, reading their rows from disk as training does
        start = time.perf_counter()
        rows = np.sort(rng.choice(len(dataset), size=min(config.batch_size, len(dataset)), replace=False))
        batch = batch_tensors(dataset.take(rows), dataset.configs, config.device)
        out = net(batch["x"], batch["q"], gradient_rows=round(loss_config.gradient_share * len(rows)))
        loss = loss_fn(out, batch["distance"], batch["normal"], batch["weight"], loss_config)["total"]
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
        if config.device != "cpu":
            torch.cuda.synchronize()  # the GPU runs behind the Python that queues its work
        times.append(time.perf_counter() - start)
    step = float(np.median(times[2:]))  # the first steps pay for allocation
    # Validation: one forward + first-order gradient per row, about a third of a training step per row.
    validation = step / 3 * min(config.val_rows, len(dataset) // 10) / config.batch_size
    steps = config.steps_per_epoch or int(np.ceil(0.8 * len(dataset) / config.batch_size))
    return max(1, int(60 * minutes / (steps * step + validation)))


def timed(config: TrainConfig, dataset: Dataset, minutes: float, out: Path) -> TrainConfig:
    """``config`` with the epochs planned to fit ``minutes`` (and a hard stop at 1.25 times that).

    The plan is kept in ``out``/plan.json, so that rerunning an interrupted job resumes its training
    instead of planning a different number of epochs.
    """
    plan_file = out / "plan.json"
    plan = json.loads(plan_file.read_text()) if plan_file.exists() else {}
    key = {"data": dataset.hash, "minutes": minutes, "method": config.method,
           "batch_size": config.batch_size, "steps_per_epoch": config.steps_per_epoch}
    if plan.get("key") != key:
        plan = {"key": key, "epochs": plan_epochs(dataset, config, minutes)}
        write_text(plan_file, json.dumps(plan, indent=1))
    return replace(config, epochs=plan["epochs"], max_minutes=minutes * 1.25)


def fit(source: str | os.PathLike | Body, out: str | os.PathLike, config: FitConfig | None = None) -> dict:
    """Fit a ReDSDF to a static body (a demo name, a mesh path or a Body) and evaluate it.

    Writes into ``out``: data/ (the dataset), model.safetensors + model.json, eval.json + eval.md,
    pictures/, and fit_config.json. Rerunning continues an interrupted fit: a complete dataset is
    reused and an interrupted training resumes.
    Returns the evaluation report.
    """
    config = config or budget("default")
    body = source if isinstance(source, Body) else load_body(source)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    dataset = dataset_for(body, out / "data", config.data, source)
    if config.train_minutes is not None:
        config = replace(config, train=timed(config.train, dataset, config.train_minutes, out))
    write_text(out / "fit_config.json", json.dumps(asdict(config), indent=1))
    model = train(dataset, out, config.train)
    report = evaluate(model, body, config=config.eval)
    record_evaluation(model, out, report)
    from redsdf.evaluation.pictures import write_pictures

    write_pictures(model, body, out / "pictures", resolution=config.picture_resolution,
                   mesh_resolution=config.mesh_resolution)
    return report


def record_evaluation(model: LearnedField, out: Path, report: dict) -> None:
    """Write eval.json and eval.md into ``out`` and the summary into the checkpoint's metadata."""
    write_report(report, out / "eval.json", out / "eval.md")
    kept = ("mae_mm", "rmse_mm", "relative_error", "sign_accuracy", "points", "gradient_norm_mean")
    summary = {band: {k: v for k, v in report[band].items() if k in kept}
               for band in report if band in ("near", "mid", "far") or band.startswith("far_")}
    for key in ("chamfer_mm", "configurations", "sign_accuracy_by_distance", "dangerous_misses", "blend",
                "safety_margin"):
        if key in report:
            summary[key] = report[key]
    extra = {"evaluation": summary}
    if report.get("safety_margin", {}).get("metres") is not None:
        over = f" over {report['configurations']['count']} held-out configurations" if "configurations" in report \
            else ""
        extra["safety_margin"] = {**report["safety_margin"], "measured_on": f"{report['all']['points']} fresh query "
                                  f"points{over} (redsdf.evaluation.evaluate.safety_margin, seed {report['config']['seed']})"}
    checkpoint.save(model, out, extra=extra)


def dataset_for(body: Body, path: Path, config: SurfaceDataConfig, source) -> Dataset:
    """The dataset at ``path`` if it is complete and was made from this body with this config; else build it."""
    try:
        existing = Dataset(path)
        if existing.body["fingerprint"] == body.fingerprint and existing.meta["info"]["config"] == asdict(config):
            return existing
    except DatasetError:
        pass
    return build_static(body, path, config, source=None if isinstance(source, Body) else str(source))


@dataclass
class ArticulatedFitConfig:
    """``fit`` for an articulated body: per-configuration data, training, held-out evaluation, pictures."""

    data: ArticulatedDataConfig = field(default_factory=ArticulatedDataConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)
    eval_configs: int = 200  # held-out configurations, drawn with another seed than the data's
    train_minutes: float | None = None
    workers: int | None = None  # data generation processes (default: all cores)
    picture_resolution: int = 200
    mesh_resolution: int = 96


def articulated_budget(name: str) -> ArticulatedFitConfig:
    """The budgets of ``budget`` for articulated bodies, in steps: configurations, points per configuration and
    training steps (``minute`` 4,500 steps of a 128-wide network, ``default`` 17,000 of a 256-wide one, which
    took TIAGo++'s shipped network 28 minutes here, ``hour`` twice that)."""
    small_eval = EvalConfig(near_points=2_000, mid_points=1_000, far_points=1_000, chamfer_resolution=0)
    presets = {
        "tiny": ArticulatedFitConfig(ArticulatedDataConfig(configs=4, surface_points=1_000, configs_per_shard=2),
                                     TrainConfig(epochs=2, steps_per_epoch=3, batch_size=256, val_rows=2_000,
                                                 model=ReDSDFConfig(hidden=64)),
                                     small_eval, eval_configs=2, picture_resolution=40, mesh_resolution=32),
        # Few configurations are memorised, not learned (docs/articulated.md): many with few points each.
        "minute": ArticulatedFitConfig(ArticulatedDataConfig(configs=240, surface_points=500),
                                       TrainConfig(epochs=90, steps_per_epoch=50, batch_size=2048, val_rows=10_000,
                                                   model=ReDSDFConfig(hidden=128)),
                                       replace(small_eval, near_points=10_000, mid_points=5_000, far_points=5_000),
                                       eval_configs=20, picture_resolution=120, mesh_resolution=64),
        "default": ArticulatedFitConfig(ArticulatedDataConfig(configs=2000, surface_points=2_500),
                                        TrainConfig(epochs=85, steps_per_epoch=200, model=ReDSDFConfig(hidden=256)),
                                        replace(EvalConfig(), chamfer_resolution=0)),
        "hour": ArticulatedFitConfig(ArticulatedDataConfig(configs=4000, surface_points=3_000),
                                     TrainConfig(epochs=85, steps_per_epoch=400),
                                     replace(EvalConfig(), chamfer_resolution=0)),
    }
    if name not in presets:
        raise ValueError(f"unknown budget '{name}'; known: {', '.join(presets)}")
    return presets[name]


def held_out_configurations(body, count: int, seed: int = 0) -> np.ndarray:
    """(count, dof) collision-free configurations drawn with seed [seed, 1000003], which no training shard uses
    (shard k draws with [seed, k]): the held-out set of both kinds of articulated model."""
    from redsdf.geometry.articulated import sample_configurations

    return sample_configurations(body, count, seed=[seed, 1_000_003])[0]


def fit_articulated(body, out: str | os.PathLike, config: ArticulatedFitConfig | None = None,
                    ray_address: str | None = None) -> dict:
    """Fit a ReDSDF d(x, q) to an articulated body and evaluate it on configurations it never saw.

    Writes into ``out``: data/, model.safetensors + model.json, eval.json + eval.md (held-out configurations),
    pictures/ (at the reference configuration) and fit_config.json. Rerunning resumes every stage.
    """
    from redsdf.data.generate import build_articulated
    from redsdf.evaluation.pictures import write_pictures

    config = config or articulated_budget("default")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    dataset = build_articulated(body, out / "data", config.data, workers=config.workers, ray_address=ray_address,
                                progress=config.train.progress)
    if config.train_minutes is not None:
        config = replace(config, train=timed(config.train, dataset, config.train_minutes, out))
    write_text(out / "fit_config.json", json.dumps(asdict(config), indent=1))
    model = train(dataset, out, config.train)
    held_out = held_out_configurations(body, config.eval_configs, config.data.seed)
    report = evaluate_configurations(model, body, held_out, config.eval, progress=config.train.progress)
    record_evaluation(model, out, report)
    write_pictures(model, body.posed(body.default_q), out / "pictures", q=body.default_q,
                   resolution=config.picture_resolution, mesh_resolution=config.mesh_resolution)
    return report
