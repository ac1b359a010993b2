"""Training data of an articulated body, one shard of configurations at a time, over all local cores or a Ray
cluster; resumable: shards on disk are kept, the rest are made (paper III-A and III-B, "Data generation")."""

from __future__ import annotations

import json
import os
import sys
from dataclasses import asdict, dataclass

import numpy as np

from redsdf.data.dataset import Dataset, DatasetWriter, make_rows
from redsdf.errors import DatasetError
from redsdf.geometry.articulated import ArticulatedBody, body_from_spec, sample_configurations
from redsdf.parallel import map_unordered
from redsdf.data.surface import sample_posed

# The authors' levels (metres; field notes): TIAGo's are the static ones without +1 mm, the human's are denser
# near the surface. Both plus the surface itself, as for static bodies (augment.PAPER_STATIC_LEVELS).
PAPER_ROBOT_LEVELS = (0.0, 0.0025, 0.005, 0.01, 0.02, 0.03, 0.05, 0.08, 0.12, 0.16, 0.2, 0.25, 0.3, 0.4, 0.5,
                      -0.0025, -0.005, -0.01, -0.05, -0.1, -0.15)
PAPER_HUMAN_LEVELS = (0.0, -0.1, -0.05, -0.025, -0.01, -0.0075, -0.005, -0.0025, -0.001, 0.001, 0.0025, 0.005,
                      0.0075, 0.01, 0.025, 0.05, 0.075, 0.1, 0.15, 0.2, 0.25, 0.3, 0.35, 0.4, 0.45, 0.5)


@dataclass
class ArticulatedDataConfig:
    """How per-configuration data is made; defaults follow the authors' TIAGo data (III-A, III-B)."""

    configs: int = 1000  # configurations (the authors: 10,000 for TIAGo)
    route: str = "dense"  # "dense": points and normals from the posed triangles; "sensor": virtual depth cameras
    surface_points: int = 10_000  # dense route, per configuration (the authors' TIAGo clouds: about 10k)
    views: int = 14  # sensor route (III-A)
    resolution: int = 256
    levels: tuple[float, ...] = PAPER_ROBOT_LEVELS  # metres
    downsample: float = 0.2  # fraction of augmented rows kept (the authors: 0.2 for TIAGo, 0.1 for humans)
    far_fraction: float = 0.2  # far-field rows, as for static bodies (dataset.SurfaceDataConfig)
    far_outer: float = 5.0
    reject_collisions: bool = True  # drop self-colliding configurations (III-B)
    labels: str = "exact"  # "level": the paper's, each row labelled with its level and its point's normal;
    # "exact": the same rows labelled with the exact distance and gradient, which the meshes give. Near links
    # that touch, or at edges, the nearest-point test lets rows through whose level is wrong by up to the level
    # (measured on a two-box arm: 2 cm rows 1.4 mm from the surface); exact labels remove that error
    configs_per_shard: int = 8
    seed: int = 0
    poses: str | None = None  # a .npy file of (C, dof) configurations to take in order instead of sampling them
    # (the poses of motion clips, paper III-B's humans); its hash is part of the dataset's identity

    def __post_init__(self) -> None:
        if self.route not in ("dense", "sensor"):
            raise ValueError(f"route must be 'dense' or 'sensor', got '{self.route}'")
        if self.labels not in ("exact", "level"):
            raise ValueError(f"labels must be 'exact' or 'level', got '{self.labels}'")
        if self.configs < 1 or self.surface_points < 1 or self.configs_per_shard < 1:
            raise ValueError("configs, surface_points and configs_per_shard must be positive")
        self.levels = tuple(float(v) for v in self.levels)

    @property
    def shards(self) -> int:
        return -(-self.configs // self.configs_per_shard)

    def shard_size(self, index: int) -> int:
        return min(self.configs_per_shard, self.configs - index * self.configs_per_shard)


_BODIES: dict[str, ArticulatedBody] = {}  # per worker process: the body is built once, not once per shard


def _body(spec: dict) -> ArticulatedBody:
    key = json.dumps(spec, sort_keys=True)
    if key not in _BODIES:
        _BODIES[key] = body_from_spec(spec)
    return _BODIES[key]


def make_shard(spec: dict, config: dict, index: int) -> tuple[int, np.ndarray, np.ndarray, dict]:
    """Shard ``index``: its configurations (sampled with seed (seed, index)) and their rows, ROW dtype.

    A pure function of its arguments, so that any process or Ray worker makes the same shard.
    """
    import torch

    torch.set_num_threads(1)
    body = _body(spec)
    config = ArticulatedDataConfig(**config)
    first = index * config.configs_per_shard
    if config.poses is not None:  # given poses (motion clips) are taken as they are
        configs = body.check_q(np.load(config.poses)[first:first + config.shard_size(index)])
        record = {"attempts": len(configs), "accepted": len(configs), "rejected": 0, "from": "poses"}
    else:
        configs, record = sample_configurations(body, config.shard_size(index), seed=[config.seed, index],
                                                reject_collisions=config.reject_collisions)
    rows = [configuration_rows(body, q, config, seed=[config.seed, index, k], config_index=first + k)
            for k, q in enumerate(configs)]
    return index, np.concatenate(rows), configs, record


def configuration_rows(body: ArticulatedBody, q: np.ndarray, config: ArticulatedDataConfig, seed,
                       config_index: int) -> np.ndarray:
    """Surface points of the body in configuration q, augmented along their normals, with far rows (ROW)."""
    from redsdf.data.augment import Augmented, along_normals, concatenate, downsample, far_field

    rng = np.random.default_rng(seed)
    if config.route == "dense":
        points, normals = sample_posed(body, q, config.surface_points, seed=int(rng.integers(2**31)))
    else:
        from redsdf.data.surface import sample_sensor

        points, normals = sample_sensor(body.posed(q), views=config.views, resolution=config.resolution,
                                        seed=int(rng.integers(2**31)))
    rows = along_normals(points, normals, np.asarray(config.levels))
    rows = downsample(rows, config.downsample, seed=int(rng.integers(2**31)))
    if config.far_fraction > 0:
        far = far_field(points, body.centre, body.radius, int(config.far_fraction * len(rows)), config.far_outer,
                        seed=int(rng.integers(2**31)))
        rows = concatenate(rows, far)
    if config.labels == "exact":
        x = rows.x.astype(np.float32).astype(np.float64)  # label the point as stored
        distance, gradient = body.exact(x, q)
        rows = Augmented(x, distance, gradient, rows.weight, rows.source)
    return make_rows(rows.x, rows.normal, rows.distance, rows.weight, rows.source, config_index)


def build_articulated(body: ArticulatedBody, out: str | os.PathLike, config: ArticulatedDataConfig | None = None,
                      workers: int | None = None, ray_address: str | None = None, progress: bool = True) -> Dataset:
    """Make (or finish) the dataset of ``body`` at ``out``: ``config.configs`` configurations in shards.

    Shards already written are kept, so an interrupted run continues where it stopped. Shards are made by
    ``workers`` local processes (default: all cores), or by the Ray cluster at ``ray_address`` ("local" starts
    one on this machine); this process writes every shard, atomically.
    """
    config = config or ArticulatedDataConfig()
    info = {"route": config.route, "augmentation": "redsdf", "levels": list(config.levels),
            "config": json.loads(json.dumps(asdict(config)))}
    if config.poses is not None:
        info["poses_sha256"] = _check_poses(config.poses, config.configs, body.dof)
    try:
        done = Dataset(out)
        if done.body.get("fingerprint") == body.fingerprint and done.meta["info"] == info:
            return done
    except DatasetError:
        pass
    writer = DatasetWriter(out, body.describe(), body.joint_names, info)
    pending = [k for k in range(config.shards) if k not in writer.done_shards]
    spec, values = body.spec.to_dict(), asdict(config)
    bar = _progress(progress, total=config.configs, initial=config.configs - sum(config.shard_size(k) for k in pending))
    results = map_unordered(make_shard, [(spec, values, index) for index in pending],
                            workers=workers or os.cpu_count() or 1, ray_address=ray_address)
    for index, rows, configs, record in results:
        writer.add_shard(index, rows, configs=configs.tolist(), sampling=record)
        bar.update(len(configs))
    bar.close()
    shards = sorted(writer.meta["shards"], key=lambda s: s["index"])
    configs = np.concatenate([np.asarray(s["configs"], dtype=np.float64).reshape(-1, body.dof) for s in shards])
    return writer.finish(configs)


def _check_poses(path: str, count: int, dof: int) -> str:
    """The SHA-256 of a poses file, after checking it holds at least ``count`` poses of ``dof`` values."""
    import hashlib

    try:
        poses = np.load(path)
    except (OSError, ValueError) as exc:
        raise DatasetError(f"cannot read poses {path}: {exc}") from None
    if poses.ndim != 2 or poses.shape[1] != dof or len(poses) < count:
        raise DatasetError(f"poses {path} must be at least ({count}, {dof}); got {poses.shape}")
    return hashlib.sha256(open(path, "rb").read()).hexdigest()[:16]


def _progress(enabled: bool, total: int, initial: int):
    from tqdm.auto import tqdm

    return tqdm(total=total, initial=initial, desc="configurations", unit="config", disable=not enabled,
                file=sys.stderr, dynamic_ncols=True, smoothing=0.1)


def human_data_config(**overrides) -> ArticulatedDataConfig:
    """The authors' human data: their 25 levels (plus the surface) and down-sampling 0.1 (field notes)."""
    return ArticulatedDataConfig(**{"levels": PAPER_HUMAN_LEVELS, "downsample": 0.1, **overrides})
