"""The one training loop: Adam on eq. 4, validation every epoch, best checkpoint, early stopping, resume."""

from __future__ import annotations

import json
import math
import os
import sys
import time
import warnings
from dataclasses import asdict, dataclass, field, replace
from typing import Callable
from pathlib import Path

import numpy as np
import torch

from redsdf.atomic import atomic_path, write_text
from redsdf.data.dataset import Dataset
from redsdf.errors import RedsdfError
from redsdf.training.loss import (DeepSDFLossConfig, ECoMaNNLossConfig, LossConfig, deepsdf_loss, ecomann_loss,
                         redsdf_loss)
from redsdf.model import checkpoint
from redsdf.model.baselines import DeepSDFConfig, ECoMaNNConfig
from redsdf.model.field import LearnedField
from redsdf.model.redsdf import ReDSDFConfig

RESUME = "resume"


@dataclass(frozen=True)
class Method:
    """A trainable field: its network's config type, its loss config type and its loss function."""

    model: type
    loss: type
    loss_fn: Callable


METHODS = {
    "redsdf": Method(ReDSDFConfig, LossConfig, redsdf_loss),
    "deepsdf": Method(DeepSDFConfig, DeepSDFLossConfig, deepsdf_loss),
    "ecomann": Method(ECoMaNNConfig, ECoMaNNLossConfig, ecomann_loss),
}


@dataclass
class TrainConfig:
    """Optimisation settings. The paper gives only Adam and the 0.8/0.1/0.1 split (III-A); the rest are ours."""

    epochs: int = 100  # upper bound on passes over the training rows
    steps_per_epoch: int | None = None  # None: one full pass over the training rows per epoch
    batch_size: int = 4096
    lr: float = 1e-3  # Adam (III-A); cosine-decayed to lr * final_lr_factor over the epochs
    final_lr_factor: float = 0.01
    patience: int = 15  # early stopping: epochs without a better validation score (``select_on``)
    select_on: str = "near_mae"  # the validation score that picks the checkpoint and stops early: "near_mae",
    # the distance error of validation rows within ``near_band`` of the surface, or "total", the loss. The loss
    # is mostly its normal term by what varies (88 % on the first shipped table), so its best epoch was not the
    # most accurate one
    near_band: float = 0.03  # metres: |target| below which a validation row counts as near (EvalConfig.near)
    val_rows: int = 50_000  # validation rows evaluated each epoch (a fixed random subset)
    split: tuple[float, float, float] = (0.8, 0.1, 0.1)  # by configuration, or by surface point (III-A)
    seed: int = 0
    threads: int | None = None  # torch threads; None leaves torch's default
    device: str = "cpu"  # "cuda" trains on the GPU (rows are read on the CPU and sent per step); the checkpoint
    # is written and loaded on the CPU either way
    max_minutes: float | None = None  # stop after this wall-clock time (checked after every step)
    progress: bool = True
    init: str | None = None  # start from this checkpoint's weights (fine-tuning); same architecture and body
    method: str = "redsdf"  # which network and loss: redsdf (the paper), deepsdf or ecomann (its baselines)
    model: ReDSDFConfig | DeepSDFConfig | ECoMaNNConfig = field(default_factory=ReDSDFConfig)
    loss: LossConfig | DeepSDFLossConfig | ECoMaNNLossConfig = field(default_factory=LossConfig)

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise ValueError(f"unknown method '{self.method}'; known: {', '.join(METHODS)}")
        method = METHODS[self.method]
        if not isinstance(self.model, method.model) or not isinstance(self.loss, method.loss):
            raise ValueError(f"method '{self.method}' needs a {method.model.__name__} and a {method.loss.__name__}, "
                             f"got {type(self.model).__name__} and {type(self.loss).__name__}; use "
                             f"TrainConfig.for_method")
        if self.epochs < 1 or self.batch_size < 1:
            raise ValueError(f"epochs and batch_size must be positive, got {self.epochs}, {self.batch_size}")
        if abs(sum(self.split) - 1) > 1e-6 or min(self.split) <= 0:
            raise ValueError(f"split fractions must be positive and sum to 1, got {self.split}")
        if self.select_on not in ("near_mae", "total"):
            raise ValueError(f"select_on must be 'near_mae' or 'total', got '{self.select_on}'")
        if self.device != "cpu" and not (self.device.startswith("cuda") and torch.cuda.is_available()):
            raise ValueError(f"device '{self.device}' is not available here (torch {torch.__version__}, CUDA "
                             f"{'available' if torch.cuda.is_available() else 'not available'}); use cpu")

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def for_method(cls, method: str, **overrides) -> "TrainConfig":
        """The default config of ``method`` with its own network and loss configs, then ``overrides``."""
        if method not in METHODS:
            raise ValueError(f"unknown method '{method}'; known: {', '.join(METHODS)}")
        values = {"model": METHODS[method].model(), "loss": METHODS[method].loss(), **overrides}
        return cls(method=method, **values)


def batch_tensors(rows: np.ndarray, configs: np.ndarray, device: str = "cpu") -> dict[str, torch.Tensor]:
    """Dataset rows (ROW array) as float32 tensors x (N, 3), q (N, dof), distance (N,), normal (N, 3), weight (N,)
    on ``device``."""
    tensors = {"x": torch.from_numpy(np.ascontiguousarray(rows["x"])),
               "q": torch.from_numpy(configs[rows["config"]].astype(np.float32)),
               "distance": torch.from_numpy(np.ascontiguousarray(rows["distance"])),
               "normal": torch.from_numpy(np.ascontiguousarray(rows["normal"])),
               "weight": torch.from_numpy(np.ascontiguousarray(rows["weight"]))}
    return {k: v.to(device, non_blocking=True) for k, v in tensors.items()}


def _evaluate_loss(net, batch: dict, method: Method, config, near_band: float = 0.03,
                   chunk: int = 16384) -> dict[str, float]:
    """The method's loss, the distance MAE (metres) and ``near_mae``, the MAE of rows with |target| < near_band
    (metres), on a batch, in chunks, without a training graph."""
    totals: dict[str, float] = {}
    n = len(batch["x"])
    near = batch["distance"].abs() < near_band
    near_error = 0.0
    for start in range(0, n, chunk):
        part = {k: v[start:start + chunk] for k, v in batch.items()}
        out = net(part["x"], part["q"], create_graph=False)
        terms = method.loss_fn(out, part["distance"], part["normal"], part["weight"], config)
        error = (out.distance - part["distance"]).abs()
        terms["mae"] = error.mean()
        near_error += float(error[near[start:start + chunk]].sum())
        for k, v in terms.items():
            totals[k] = totals.get(k, 0.0) + float(v) * len(part["x"]) / n
    totals["near_mae"] = near_error / max(int(near.sum()), 1)
    return totals


def new_model(dataset: Dataset, config) -> LearnedField:
    """An untrained network of architecture ``config`` for the dataset's body, x_c and the length scale from
    its metadata."""
    body = dataset.body
    net = checkpoint.network_for(config, dof=len(dataset.joint_names))
    limits = np.asarray(body.get("joint_limits", [[-1, 1]] * net.dof), dtype=np.float64).reshape(-1, 2)
    net.set_frame(body["centre"], body["radius"], limits[:, 0], limits[:, 1])
    return LearnedField(net, body_name=body["name"], joint_names=dataset.joint_names,
                  metadata={"body": body, "joint_units": body.get("joint_units", [])})


class _Resume:
    """Training state in MODEL/resume: weights, optimiser, epoch, best loss and the log, written atomically."""

    def __init__(self, out: Path):
        self.path = out / RESUME

    def save(self, net, optimiser, scheduler, state: dict) -> None:
        from safetensors.torch import save_file

        tensors = {f"net.{k}": v.detach().cpu().contiguous() for k, v in net.state_dict().items()}
        opt = optimiser.state_dict()
        for index, values in opt["state"].items():
            for name, value in values.items():
                tensors[f"opt.{index}.{name}"] = torch.as_tensor(value).cpu().contiguous()
        with atomic_path(self.path, directory=True) as tmp:
            save_file(tensors, str(tmp / "state.safetensors"))
            state = {**state, "param_groups": opt["param_groups"], "scheduler": scheduler.state_dict()}
            (tmp / "state.json").write_text(json.dumps(state))

    def load(self, net, optimiser, scheduler) -> dict | None:
        from safetensors.torch import load_file

        if not (self.path / "state.json").exists():
            return None
        state = json.loads((self.path / "state.json").read_text())
        tensors = load_file(str(self.path / "state.safetensors"))
        net.load_state_dict({k[4:]: v for k, v in tensors.items() if k.startswith("net.")})
        opt_state: dict = {}
        for key, value in tensors.items():
            if key.startswith("opt."):
                _, index, name = key.split(".", 2)
                opt_state.setdefault(int(index), {})[name] = value
        optimiser.load_state_dict({"state": opt_state, "param_groups": state.pop("param_groups")})
        scheduler.load_state_dict(state.pop("scheduler"))
        return state


def _initialise(model: LearnedField, source: str) -> None:
    """Copy the weights of checkpoint ``source`` into ``model``; CheckpointError unless they fit."""
    from redsdf.errors import CheckpointError

    start = checkpoint.load(source)
    if start.net.config != model.net.config or start.dof != model.dof:
        raise CheckpointError(f"--init {source}: its network ({type(start.net).__name__}, {start.net.config}, "
                              f"{start.dof} joints) is not the one being trained")
    if start.metadata.get("body", {}).get("fingerprint") != model.metadata["body"].get("fingerprint"):
        raise CheckpointError(f"--init {source} models body '{start.body_name}', not '{model.body_name}'")
    model.net.load_state_dict(start.net.state_dict())


def _distributed() -> tuple[int, int]:
    """(rank, world size); joins the process group when started by torchrun with more than one process."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world > 1 and not torch.distributed.is_initialized():
        torch.distributed.init_process_group("gloo")  # CPU processes; gloo also works where NCCL is missing
    return int(os.environ.get("RANK", "0")), world


def train(dataset: Dataset | str | os.PathLike, out: str | os.PathLike, config: TrainConfig | None = None) -> LearnedField:
    """Train a field network on ``dataset`` and keep the best validation checkpoint in ``out``.

    Resumes from ``out``/resume when it exists and was made with the same data and configuration.
    Under ``torchrun --nproc-per-node N`` it trains data-parallel (DDP): every process takes 1/N of each batch,
    gradients are averaged, so the run follows the single-process one; process 0 writes the files.
    Returns the best model (also saved in ``out`` as model.safetensors + model.json).
    """
    config = config or TrainConfig()
    rank, world = _distributed()
    if config.batch_size % world:
        raise RedsdfError(f"batch size {config.batch_size} does not split evenly over {world} processes")
    dataset = dataset if isinstance(dataset, Dataset) else Dataset(dataset)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    if config.threads:
        torch.set_num_threads(config.threads)
    torch.manual_seed(config.seed)
    split = dataset.split(config.split, seed=config.seed)
    if len(split.train) == 0 or len(split.val) == 0:
        raise RedsdfError(f"dataset {dataset.path} is too small to split: {len(dataset)} rows")
    rng = np.random.default_rng(config.seed)
    val_rows = np.sort(rng.choice(split.val, size=min(config.val_rows, len(split.val)), replace=False))
    val_batch = batch_tensors(dataset.take(val_rows), dataset.configs, config.device)

    model = new_model(dataset, config.model)
    if config.init:
        _initialise(model, config.init)
    net = model.net.to(config.device).train()
    if world > 1:
        # The double backward of the normal terms leaves some gradients transposed; DDP copies them, correctly.
        warnings.filterwarnings("ignore", message="Grad strides do not match bucket view strides")
    step_net = net if world == 1 else torch.nn.parallel.DistributedDataParallel(net)
    method = METHODS[config.method]
    loss_config = bind_loss(config.loss, net)
    steps = config.steps_per_epoch or math.ceil(len(split.train) / config.batch_size)
    optimiser = torch.optim.Adam(net.parameters(), lr=config.lr)
    scheduler = torch.optim.lr_scheduler.CosineAnnealingLR(optimiser, T_max=config.epochs * steps,
                                                           eta_min=config.lr * config.final_lr_factor)
    fingerprint = {"data": dataset.hash, "config": config.to_dict()}
    for key in ("progress", "max_minutes", "threads", "device"):  # settings that do not change what is computed
        fingerprint["config"].pop(key)
    fingerprint = json.loads(json.dumps(fingerprint))  # as state.json holds it: tuples become lists
    resume = _Resume(out)
    state = resume.load(net, optimiser, scheduler)
    if state is not None and state["fingerprint"] != fingerprint:
        raise RedsdfError(f"{out} holds an interrupted training of other data or settings; "
                          f"use another --out or delete {out / RESUME}")
    state = state or {"fingerprint": fingerprint, "epoch": 0, "best": math.inf, "best_epoch": -1,
                      "since_best": 0, "log": [], "seconds": 0.0}
    started = time.monotonic() - state["seconds"]
    writer = rank == 0
    bar = _progress(replace(config, progress=config.progress and writer), total=config.epochs * steps,
                    initial=state["epoch"] * steps)
    while state["epoch"] < config.epochs and state["since_best"] < config.patience:
        epoch, first = state["epoch"], state.get("step", 0)
        train_terms, last = _train_epoch(step_net, dataset, split.train, config, loss_config, steps, epoch,
                                         optimiser, scheduler, bar, part=(rank, world), first_step=first,
                                         out_of_time=lambda: _out_of_time(config, time.monotonic() - started, world))
        finished = last == steps  # else the time budget ran out within the epoch, after step ``last``
        net.eval()
        val_terms = _evaluate_loss(net, val_batch, method, loss_config, config.near_band)
        net.train()
        state["epoch"], state["step"] = (epoch + 1, 0) if finished else (epoch, last)
        state["seconds"] = time.monotonic() - started
        state["log"].append({"epoch": epoch + 1, "steps": last - first, "seconds": round(state["seconds"], 2),
                             "lr": scheduler.get_last_lr()[0], "train": train_terms, "val": val_terms})
        # Only whole epochs compete for the best checkpoint, so that a run resumed after an interruption picks
        # what the uninterrupted run picks; a run stopped within its first epoch still leaves a model.
        if finished and val_terms[config.select_on] < state["best"]:
            state.update(best=val_terms[config.select_on], best_epoch=epoch + 1, since_best=0)
            if writer:
                checkpoint.save(model, out, extra=_training_record(dataset, split, config, state))
        elif finished:
            state["since_best"] += 1
        elif state["best_epoch"] < 0 and writer:
            checkpoint.save(model, out, extra=_training_record(dataset, split, config, state))
        if writer:
            resume.save(net, optimiser, scheduler, state)
            write_text(out / "training_log.json", json.dumps(state["log"], indent=1))
        bar.set_postfix(loss=f"{train_terms['total']:.2e}", val_near_mm=f"{val_terms['near_mae'] * 1e3:.2f}")
        if not finished or _out_of_time(config, state["seconds"], world):
            break
    bar.close()
    if world > 1:
        torch.distributed.barrier()  # the others read the checkpoint process 0 has just written
    return checkpoint.load(out)


def _out_of_time(config: TrainConfig, seconds: float, world: int) -> bool:
    """Whether the time budget is spent; under DDP process 0's clock decides, so all processes stop together."""
    over = torch.tensor([float(config.max_minutes is not None and seconds > 60 * config.max_minutes)])
    if world > 1:
        torch.distributed.broadcast(over, src=0)
    return bool(over.item())


def bind_loss(loss_config, net):
    """The loss config with the network's length scale where the loss works in normalised units (DeepSDF)."""
    if hasattr(loss_config, "length"):
        return replace(loss_config, length=float(net.length))
    return loss_config


def _train_epoch(net, dataset: Dataset, train_rows: np.ndarray, config: TrainConfig, loss_config, steps: int,
                 epoch: int, optimiser, scheduler, bar, part: tuple[int, int] = (0, 1), first_step: int = 0,
                 out_of_time: Callable[[], bool] = lambda: False) -> tuple[dict[str, float], int]:
    """Steps ``first_step`` to ``steps`` of an epoch; stops early, after any step, once ``out_of_time()``.
    Returns the mean of each loss term over the steps taken, and the step it ended at (``steps`` if finished)."""
    # The order depends on (seed, epoch) only, so a resumed run sees the same batches as an uninterrupted one.
    order = np.random.default_rng([config.seed, epoch]).permutation(len(train_rows))
    sums: dict[str, float] = {}
    taken, step = 0, first_step
    for step in range(first_step, steps):
        start = (step * config.batch_size) % len(order)
        picked = np.sort(train_rows[order[start:start + config.batch_size]])
        # A random share of the batch carries the loss's gradient terms (the first rows of the network's input).
        # The choice is made over the whole batch and each process takes its share of both kinds, so that DDP
        # follows the single-process run.
        shuffled = np.random.default_rng([config.seed, epoch, step]).permutation(len(picked))
        with_gradient = round(loss_config.gradient_share * len(picked))
        rank, world = part
        mine_with = shuffled[:with_gradient][rank::world]
        mine = np.concatenate([mine_with, shuffled[with_gradient:][rank::world]])
        batch = batch_tensors(dataset.take(picked[mine]), dataset.configs, config.device)
        out = net(batch["x"], batch["q"], gradient_rows=len(mine_with))
        terms = METHODS[config.method].loss_fn(out, batch["distance"], batch["normal"], batch["weight"], loss_config)
        optimiser.zero_grad(set_to_none=True)
        terms["total"].backward()
        optimiser.step()
        scheduler.step()
        for k, v in terms.items():
            sums[k] = sums.get(k, 0.0) + float(v.detach())
        taken += 1
        bar.update(1)
        if step % 20 == 0:
            bar.set_postfix(loss=f"{float(terms['total'].detach()):.2e}")
        if config.max_minutes is not None and out_of_time() and step + 1 < steps:  # the budget holds to the step
            return {k: v / taken for k, v in sums.items()}, step + 1
    return {k: v / max(taken, 1) for k, v in sums.items()}, steps


def _training_record(dataset: Dataset, split, config: TrainConfig, state: dict) -> dict:
    """What goes into model.json about how the model was trained."""
    return {"training": {"data_hash": dataset.hash, "data_path": str(dataset.path), "rows": len(dataset),
                         "split_by": split.by, "train_rows": len(split.train), "val_rows": len(split.val),
                         "test_rows": len(split.test), "best_epoch": state["best_epoch"],
                         "selected_on": config.select_on, "best_val_score": state["best"], "seconds": round(state["seconds"], 1),
                         "config": config.to_dict(), "torch": torch.__version__}}


def _progress(config: TrainConfig, total: int, initial: int):
    from tqdm.auto import tqdm

    return tqdm(total=total, initial=initial, desc="train", unit="step", disable=not config.progress,
                file=sys.stderr, dynamic_ncols=True)
