"""Training data on disk: shards of rows (x, normal, target distance, weight, configuration, source point),
memory-mapped so that datasets larger than RAM can be read, written so that a crash leaves nothing complete-looking."""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

from redsdf.atomic import atomic_path, write_text
from redsdf.errors import DatasetError

FORMAT = "redsdf-dataset"
FORMAT_VERSION = 1
ROW = np.dtype([
    ("x", "<f4", (3,)),  # query point, metres, body base frame
    ("normal", "<f4", (3,)),  # unit normal of the surface point the row was augmented from
    ("distance", "<f4"),  # target signed distance, metres
    ("weight", "<f4"),  # augmentation weight M / M_s (paper III-A)
    ("config", "<i4"),  # row of configs.npy this point belongs to
    ("source", "<i4"),  # surface point it was augmented from, unique within its configuration
])
META = "meta.json"
CONFIGS = "configs.npy"


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def make_rows(x, normal, distance, weight, source, config: int | np.ndarray = 0) -> np.ndarray:
    """Pack columns into an (N,) structured array of dtype ROW (shapes: x, normal (N, 3); others (N,))."""
    rows = np.empty(len(x), dtype=ROW)
    rows["x"], rows["normal"], rows["distance"] = x, normal, distance
    rows["weight"], rows["source"], rows["config"] = weight, source, config
    return rows


class DatasetWriter:
    """Writes a dataset shard by shard; resumable: shards already on disk are listed in ``done_shards``.

    meta.json is rewritten atomically after each shard and says ``complete: false`` until ``finish``;
    readers refuse an incomplete dataset, so an interrupted write never looks complete.
    """

    def __init__(self, path: str | os.PathLike, body: dict, joint_names: tuple[str, ...], info: dict):
        self.path = Path(path)
        self.path.mkdir(parents=True, exist_ok=True)
        body, info = json.loads(json.dumps(body)), json.loads(json.dumps(info))  # as meta.json will hold them
        meta_path = self.path / META
        existing = _read_meta(self.path) if meta_path.exists() else None
        if existing and (existing["body"] != body or existing["complete"]):
            raise DatasetError(f"{self.path} already holds a {'complete ' if existing['complete'] else ''}dataset "
                               f"for body '{existing['body'].get('name')}'; choose another --out or delete it")
        if existing and existing["info"] != info:
            raise DatasetError(f"{self.path} holds an unfinished dataset made with other settings; rerun with the "
                               f"same settings to finish it, or choose another --out")
        self.meta = existing or {"format": FORMAT, "version": FORMAT_VERSION, "complete": False, "body": body,
                                 "joint_names": list(joint_names), "info": info, "shards": []}
        if not existing:
            self._write_meta()

    @property
    def done_shards(self) -> set[int]:
        return {s["index"] for s in self.meta["shards"]}

    def add_shard(self, index: int, rows: np.ndarray, **record) -> None:
        """Write shard ``index`` (an (N,) ROW array) atomically and record it, with ``record`` (JSON-able)."""
        if rows.dtype != ROW:
            raise TypeError(f"rows must have dtype ROW, got {rows.dtype}")
        name = f"shard-{index:05d}.npy"
        with atomic_path(self.path / name) as tmp:
            with open(tmp, "wb") as f:
                np.save(f, rows)
        self.meta["shards"] = [s for s in self.meta["shards"] if s["index"] != index]
        self.meta["shards"].append({"index": index, "file": name, "rows": int(len(rows)),
                                    "sha256": _sha256(self.path / name), **record})
        self.meta["shards"].sort(key=lambda s: s["index"])
        self._write_meta()

    def finish(self, configs: np.ndarray) -> "Dataset":
        """Write the (K, dof) configuration table, mark the dataset complete, and open it for reading."""
        with atomic_path(self.path / CONFIGS) as tmp:
            with open(tmp, "wb") as f:
                np.save(f, np.asarray(configs, dtype=np.float64))
        digest = hashlib.sha256("".join(s["sha256"] for s in self.meta["shards"]).encode())
        digest.update(_sha256(self.path / CONFIGS).encode())
        self.meta.update(complete=True, rows=int(sum(s["rows"] for s in self.meta["shards"])),
                         configs=int(len(configs)), hash=digest.hexdigest())
        self._write_meta()
        return Dataset(self.path)

    def _write_meta(self) -> None:
        write_text(self.path / META, json.dumps(self.meta, indent=1))


def _read_meta(path: Path) -> dict:
    try:
        meta = json.loads((path / META).read_text())
    except FileNotFoundError:
        raise DatasetError(f"not a redsdf dataset (no {META}): {path}") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise DatasetError(f"dataset metadata is corrupted: {path / META}: {exc}") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise DatasetError(f"not a redsdf dataset: {path / META}")
    return meta


@dataclass(frozen=True)
class Split:
    """Row indices (sorted) of the train, validation and test parts, and what was held out."""

    train: np.ndarray
    val: np.ndarray
    test: np.ndarray
    by: str  # "config" or "source"


class Dataset:
    """A dataset on disk, read through memory maps (nothing is loaded until rows are taken)."""

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        self.meta = _read_meta(self.path)
        if not self.meta.get("complete"):
            raise DatasetError(f"dataset is incomplete (interrupted while being written?): {self.path}")
        missing = [k for k in ("shards", "configs", "hash", "body", "joint_names") if k not in self.meta]
        if missing:
            raise DatasetError(f"dataset metadata lacks {', '.join(missing)}: {self.path / META}")
        self._shards = [self._open_shard(s) for s in self.meta["shards"]]
        self._offsets = np.cumsum([0] + [len(s) for s in self._shards])
        try:
            self.configs = np.load(self.path / CONFIGS, allow_pickle=False)
        except (OSError, ValueError) as exc:
            raise DatasetError(f"dataset configurations are unreadable: {self.path / CONFIGS}: {exc}") from None
        if len(self.configs) != self.meta["configs"]:
            raise DatasetError(f"dataset has {len(self.configs)} configurations, its metadata says "
                               f"{self.meta['configs']}: {self.path}")

    def _open_shard(self, shard: dict) -> np.ndarray:
        file = self.path / shard["file"]
        try:
            rows = np.load(file, mmap_mode="r", allow_pickle=False)
        except (OSError, ValueError) as exc:
            raise DatasetError(f"dataset shard is missing, truncated or corrupted: {file}: {exc}") from None
        if rows.dtype != ROW or len(rows) != shard["rows"]:
            raise DatasetError(f"dataset shard does not match its metadata: {file} has {len(rows)} rows of "
                               f"{rows.dtype}, expected {shard['rows']}")
        return rows

    def __len__(self) -> int:
        return int(self._offsets[-1])

    @property
    def hash(self) -> str:
        """sha256 of the shards and configurations, recorded when the dataset was written."""
        return self.meta["hash"]

    @property
    def body(self) -> dict:
        return self.meta["body"]

    @property
    def joint_names(self) -> tuple[str, ...]:
        return tuple(self.meta["joint_names"])

    def verify(self) -> None:
        """Re-hash every file and compare with the metadata (reads the whole dataset)."""
        for shard in self.meta["shards"]:
            if _sha256(self.path / shard["file"]) != shard["sha256"]:
                raise DatasetError(f"dataset shard is corrupted (checksum differs): {self.path / shard['file']}")

    def column(self, name: str) -> np.ndarray:
        """One column over all rows, e.g. ``config`` or ``source`` (reads that column only)."""
        return np.concatenate([s[name] for s in self._shards])

    def take(self, rows: np.ndarray) -> np.ndarray:
        """(len(rows),) ROW array of the given row indices (sorted indices read fastest)."""
        rows = np.asarray(rows, dtype=np.int64)
        out = np.empty(len(rows), dtype=ROW)
        shard = np.searchsorted(self._offsets, rows, side="right") - 1
        for s in np.unique(shard):
            mask = shard == s
            out[mask] = self._shards[s][rows[mask] - self._offsets[s]]
        return out

    def split(self, fractions: tuple[float, float, float] = (0.8, 0.1, 0.1), seed: int = 0) -> Split:
        """Hold out whole groups: configurations when there are several, else base surface points.

        The authors split by row, so every pose (and every augmented copy of a point) was in all
        three parts and the test error said nothing about unseen data; here no group is shared.
        """
        by = "config" if len(self.configs) > 1 else "source"
        groups = self.column("config") if by == "config" else self.column("source")
        unique = np.unique(groups)
        rng = np.random.default_rng(seed)
        order = rng.permutation(len(unique))
        n_val = int(round(fractions[1] * len(unique)))
        n_test = int(round(fractions[2] * len(unique)))
        if len(unique) >= 3:  # a few configurations still get one held out for validation and one for test
            n_val, n_test = max(1, n_val), max(1, n_test)
        n_train = len(unique) - n_val - n_test
        part_of_group = np.empty(len(unique), dtype=np.int8)
        part_of_group[order[:n_train]] = 0
        part_of_group[order[n_train:n_train + n_val]] = 1
        part_of_group[order[n_train + n_val:]] = 2
        part = part_of_group[np.searchsorted(unique, groups)]
        return Split(*(np.flatnonzero(part == k) for k in range(3)), by=by)


@dataclass
class SurfaceDataConfig:
    """How surface data of a static body is made (paper III-A, "Data generation and augmentation")."""

    route: str = "dense"  # "dense": points and normals from the triangles; "sensor": virtual depth cameras
    augmentation: str = "redsdf"  # "redsdf" (III-A), or a baseline's own: "deepsdf" or "ecomann" (IV-A)
    deepsdf_points: int = 500_000  # DeepSDF's samples per shape (DeepSDF sec. 5: 500k)
    surface_points: int = 100_000  # dense route: points drawn on the surface
    views: int = 14  # sensor route: virtual depth cameras, as the authors used
    resolution: int = 256  # sensor route: pixels per side of each camera
    levels: tuple[float, ...] | None = None  # metres; None: the authors' static levels scaled to the body's size
    labels: str = "exact"  # "level": the paper's, each row labelled with its level and its point's normal, rows
    # past the medial axis rejected (thin parts lose their deep levels: the table's top kept -2.4 to -9.5 mm);
    # "exact": every row kept and labelled with the exact distance and gradient, which a mesh gives for free
    # (ArticulatedDataConfig.labels does the same for articulated bodies)
    downsample: float = 1.0  # fraction of augmented rows kept, uniformly (III-A)
    far_fraction: float = 0.2  # extra rows from radius to far_outer radii, labelled by distance to the cloud, as a
    # fraction of the augmented rows. Not in the paper (0 turns it off): without them the field between the last
    # level and far away is the blend alone, off by up to the object's size (see augment.far_field)
    far_outer: float = 5.0  # outer edge of those rows, in bounding radii (the evaluation reaches 5 r)
    near_fraction: float = 0.0  # extra rows drawn around the surface as DeepSDF draws them (Gaussian offsets of
    # surface points, exactly labelled), as a fraction of the augmented rows; not in the paper (issue 9: more
    # rows within 3 cm). Needs labels="exact"
    near_sigmas: tuple[float, ...] = (0.03, 0.01)  # their offsets' standard deviations, in bounding radii
    seed: int = 0

    def __post_init__(self) -> None:
        if self.route not in ("dense", "sensor"):
            raise ValueError(f"route must be 'dense' or 'sensor', got '{self.route}'")
        if self.labels not in ("exact", "level"):
            raise ValueError(f"labels must be 'exact' or 'level', got '{self.labels}'")
        if self.augmentation not in ("redsdf", "deepsdf", "ecomann"):
            raise ValueError(f"augmentation must be 'redsdf', 'deepsdf' or 'ecomann', got '{self.augmentation}'")
        if self.surface_points < 1:
            raise ValueError(f"surface_points must be positive, got {self.surface_points}")
        if self.near_fraction < 0 or (self.near_fraction > 0 and self.labels != "exact"):
            raise ValueError(f"near_fraction must be >= 0, and needs labels='exact'; got {self.near_fraction}, "
                             f"labels='{self.labels}'")
        if self.far_fraction < 0 or self.far_outer <= 1:
            raise ValueError(f"need far_fraction >= 0 and far_outer > 1, got {self.far_fraction}, {self.far_outer}")


def build_static(body, out: str | os.PathLike, config: SurfaceDataConfig | None = None,
                 source: str | None = None) -> Dataset:
    """Surface data of a static body, augmented along the normals, written as a dataset at ``out``.

    ``source`` (a demo name or mesh path) is recorded so that later commands can reload the body.
    """
    from redsdf.data.surface import sample_dense, sample_sensor

    config = config or SurfaceDataConfig()
    if config.augmentation == "deepsdf":  # DeepSDF samples the mesh itself, with exact labels
        rows, info = _deepsdf_rows(body, config), {}
    else:
        if config.route == "dense":
            points, normals = sample_dense(body, config.surface_points, seed=config.seed)
        else:
            points, normals = sample_sensor(body, views=config.views, resolution=config.resolution,
                                            seed=config.seed)
        make = _redsdf_rows if config.augmentation == "redsdf" else _ecomann_rows
        rows, info = make(body, points, normals, config)
        info["surface_points"] = int(len(points))
    info.update(route=config.route, augmentation=config.augmentation, config=asdict(config))
    out = Path(out)
    if (out / META).exists():
        _replace_existing(out)
    writer = DatasetWriter(out, {**body.describe(), "source": source}, body.joint_names, info)
    writer.add_shard(0, make_rows(rows.x, rows.normal, rows.distance, rows.weight, rows.source))
    return writer.finish(np.zeros((1, body.dof)))


def _redsdf_rows(body, points: np.ndarray, normals: np.ndarray, config: SurfaceDataConfig):
    """ReDSDF's augmentation (III-A), the far-field rows, and what to record about them."""
    from redsdf.data.augment import along_normals, concatenate, downsample, exact_labels, far_field, levels_for

    levels = levels_for(body.radius) if config.levels is None else np.asarray(config.levels, dtype=np.float64)
    exact = config.labels == "exact"
    rows = downsample(along_normals(points, normals, levels, reject=not exact), config.downsample, seed=config.seed)
    if config.far_fraction > 0:
        far = far_field(points, body.centre, body.radius, int(config.far_fraction * len(rows)), config.far_outer,
                        seed=config.seed)
        rows = concatenate(rows, far)
    if exact:
        rows = exact_labels(body, rows)
    if config.near_fraction > 0:
        from redsdf.data.augment import deepsdf_samples

        near = deepsdf_samples(body, int(config.near_fraction * len(rows)), seed=config.seed + 1,
                               variances=tuple(s * s for s in config.near_sigmas), uniform_fraction=0.0)
        # Each near row is its own group, numbered after every source above, so splits by source keep them apart.
        rows = concatenate(rows, replace(near, source=near.source + int(rows.source.max()) + 1))
    return rows, {"levels": levels.tolist()}


def _ecomann_rows(body, points: np.ndarray, normals: np.ndarray, config: SurfaceDataConfig):
    """ECoMaNN's own augmentation: PCA normals, fixed steps of the point spacing (ECoMaNN sec. 3)."""
    from redsdf.data.augment import ecomann_samples, pca_normals, pca_step

    step = pca_step(points)
    rows = ecomann_samples(points, pca_normals(points, reference=normals), step, seed=config.seed)
    return rows, {"step": step}


def _deepsdf_rows(body, config: SurfaceDataConfig):
    from redsdf.data.augment import deepsdf_samples

    return deepsdf_samples(body, config.deepsdf_points, seed=config.seed)


def _replace_existing(out: Path) -> None:
    """Remove a dataset previously written at ``out`` (only files this module writes)."""
    meta = _read_meta(out)
    for shard in meta["shards"]:
        (out / shard["file"]).unlink(missing_ok=True)
    (out / CONFIGS).unlink(missing_ok=True)
    (out / META).unlink()
