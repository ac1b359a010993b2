"""Augmentation of surface points along their normals to distance levels (paper III-A, after ECoMaNN)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# The authors' levels for static meshes (metres, for a table of bounding radius about 1 m), plus the
# surface itself (level 0), which the paper's list leaves out but the 0-level set depends on most.
PAPER_STATIC_LEVELS = (0.0, 0.001, 0.0025, 0.005, 0.01, 0.02, 0.03, 0.05, 0.08, 0.12, 0.16, 0.2, 0.25, 0.3,
                       0.4, 0.5, -0.0025, -0.005, -0.01, -0.05, -0.1, -0.15)
REFERENCE_RADIUS = 1.0  # metres: the object size the paper's levels were chosen for


def levels_for(radius: float, levels: tuple[float, ...] = PAPER_STATIC_LEVELS) -> np.ndarray:
    """(M,) distance levels in metres scaled from the paper's to an object of bounding radius ``radius``."""
    return np.asarray(levels, dtype=np.float64) * (radius / REFERENCE_RADIUS)


@dataclass(frozen=True)
class Augmented:
    """Augmented points: one row per accepted (surface point, level) pair."""

    x: np.ndarray  # (K, 3) metres
    distance: np.ndarray  # (K,) target signed distance, metres
    normal: np.ndarray  # (K, 3) unit normal of the surface point the row started from
    weight: np.ndarray  # (K,) M / M_accepted of that surface point (paper III-A)
    source: np.ndarray  # (K,) index of that surface point

    def __len__(self) -> int:
        return len(self.x)

    def subset(self, rows: np.ndarray) -> "Augmented":
        return Augmented(self.x[rows], self.distance[rows], self.normal[rows], self.weight[rows], self.source[rows])


def along_normals(points: np.ndarray, normals: np.ndarray, levels: np.ndarray, reject: bool = True) -> Augmented:
    """Move every surface point along its normal to every level; keep a moved point only where its closest
    surface point is still the one it started from (all of them with ``reject=False``, for rows that are then
    labelled with the exact distance, where crossing the medial axis does no harm).

    The rejection removes points that crossed the medial axis (deep inside thin parts, or into a
    concavity), whose target distance would be wrong. Each kept row is weighted by M / M_s, where M_s
    is the number of levels kept for its surface point, so that points in cluttered areas, which lose
    many levels, are not under-represented (paper III-A).

    Args:
        points: (P, 3) surface points, metres.
        normals: (P, 3) unit outward normals.
        levels: (M,) signed distance levels, metres (positive outside).
    Returns:
        the accepted rows, ordered by level then point.
    """
    from scipy.spatial import cKDTree

    points = np.asarray(points, dtype=np.float64)
    normals = np.asarray(normals, dtype=np.float64)
    levels = np.asarray(levels, dtype=np.float64)
    count = len(points)
    moved = points[None, :, :] + levels[:, None, None] * normals[None, :, :]  # (M, P, 3)
    source = np.broadcast_to(np.arange(count), (len(levels), count))
    nearest = cKDTree(points).query(moved.reshape(-1, 3), workers=-1)[1] if reject else source.reshape(-1)
    accepted = (nearest == source.reshape(-1)) | (np.repeat(levels, count) == 0.0) | (not reject)
    kept_per_point = np.bincount(source.reshape(-1)[accepted], minlength=count)
    weight_per_point = len(levels) / np.maximum(kept_per_point, 1)
    src = source.reshape(-1)[accepted]
    return Augmented(
        x=moved.reshape(-1, 3)[accepted],
        distance=np.repeat(levels, count)[accepted],
        normal=normals[src],
        weight=weight_per_point[src],
        source=src,
    )


def exact_labels(body, rows: Augmented, chunk: int = 200_000) -> Augmented:
    """``rows`` with each off-surface row's distance and normal replaced by the exact signed distance to ``body``
    and its gradient (unit); rows on the surface (target 0) keep their sampled normal, where the exact gradient's
    side is a matter of rounding. ``body`` is a Body (static) in the rows' frame."""
    from redsdf.geometry.exact import ExactDistance

    exact = ExactDistance(body)
    distance, normal = rows.distance.copy(), rows.normal.copy()
    off = np.flatnonzero(rows.distance != 0)
    for start in range(0, len(off), chunk):
        part = off[start:start + chunk]
        distance[part], normal[part] = exact(rows.x[part])
    return Augmented(rows.x, distance, normal, rows.weight, rows.source)


def downsample(rows: Augmented, fraction: float, seed: int = 0) -> Augmented:
    """A uniform random subset of ``fraction`` of the rows (paper III-A), order preserved."""
    if not 0 < fraction <= 1:
        raise ValueError(f"down-sampling fraction must be in (0, 1], got {fraction}")
    if fraction == 1:
        return rows
    rng = np.random.default_rng(seed)
    keep = np.sort(rng.choice(len(rows), size=int(round(fraction * len(rows))), replace=False))
    return rows.subset(keep)


def far_field(points: np.ndarray, centre: np.ndarray, radius: float, count: int, outer: float = 5.0,
              seed: int = 0) -> Augmented:
    """Points spread over the shell from ``radius`` to ``outer * radius`` around ``centre``, labelled with their
    distance to the surface point cloud.

    The paper's levels stop at 0.5 m, so between there and "far" the field is shaped by the inductive bias
    alone, which is off by up to the object's size. Outside the bounding sphere every point is outside the
    body, and its distance to a dense cloud is the true distance up to spacing^2 / distance; these rows teach
    the network that range from the same point cloud, with no mesh. Not in the paper: ``count=0`` turns it off.

    Args:
        points: (P, 3) surface points, metres.
        centre: (3,) x_c, metres; radius: bounding radius around it, metres.
        count: number of rows to make.
    Returns:
        rows with normal = unit direction from the nearest surface point, weight 1, and sources numbered
        from P on (each row its own group, so that splits by source spread them like the other rows).
    """
    from scipy.spatial import cKDTree

    rng = np.random.default_rng(seed)
    direction = rng.normal(size=(count, 3))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    # Uniform in distance from the centre rather than in volume: the inner part of the shell, where the
    # field bends most, gets as many rows as the outer part.
    x = np.asarray(centre) + direction * radius * rng.uniform(1.0, outer, size=(count, 1))
    distance, nearest = cKDTree(points).query(x, workers=-1)
    normal = (x - points[nearest]) / distance[:, None]
    return Augmented(x=x, distance=distance, normal=normal, weight=np.ones(count),
                     source=len(points) + np.arange(count))


def concatenate(*parts: Augmented) -> Augmented:
    """Rows of several augmentations, in order."""
    return Augmented(*(np.concatenate([getattr(p, f) for p in parts]) for f in ("x", "distance", "normal", "weight",
                                                                                   "source")))


# The baselines' own data (the ReDSDF paper trains each baseline on "approach-specific data augmentation", IV-A).

DEEPSDF_VARIANCES = (0.0025, 0.00025)  # variances of the Gaussian perturbations of surface points, in
# unit-sphere units squared (DeepSDF §5 and supplementary, data preparation)
DEEPSDF_UNIFORM_FRACTION = 0.05  # share of rows drawn uniformly around the shape. DeepSDF adds a small
# uniform share to the near-surface points; the 5 % is our round figure for it
ECOMANN_NEIGHBOURS = 16  # K of ECoMaNN's local PCA: 2 * 2^n for ambient dimension n = 3 (the authors' code)
ECOMANN_LEVELS = 9  # N_aug, the number of steps along the normal on each side (ECoMaNN's sphere experiment)


def deepsdf_samples(body, count: int, seed: int = 0, variances: tuple[float, ...] = DEEPSDF_VARIANCES,
                    uniform_fraction: float = DEEPSDF_UNIFORM_FRACTION) -> Augmented:
    """DeepSDF's training points for one body, labelled with the exact signed distance.

    The body is taken into the unit sphere around ``body.centre`` with radius ``body.radius`` (DeepSDF §5:
    each mesh is normalised into the unit sphere), which is the frame ``DeepSDFNet.set_frame(body.centre,
    body.radius)`` uses. Surface points, drawn uniformly by area, are perturbed by isotropic Gaussian noise of
    each variance in turn (so the near rows are split evenly between them), and the rest are uniform in the
    cube [-1, 1]^3 of that frame, which holds the unit sphere.

    Args:
        body: a ``redsdf.geometry.bodies.Body``, in the configuration its meshes are in.
        count: number of rows.
        seed: seed of the random generator.
        variances: noise variances in unit-sphere units squared (sigma in metres = sqrt(v) * body.radius).
        uniform_fraction: share of the rows drawn uniformly in the cube.
    Returns:
        ``count`` rows: x (metres, body frame), exact signed distance (metres, positive outside), normal = the
        exact gradient (unit), weight 1, and source = row index (every row its own group).
    """
    from redsdf.geometry.exact import ExactDistance
    from redsdf.data.surface import sample_dense

    if count < 1:
        raise ValueError(f"count must be positive, got {count}")
    if not 0 <= uniform_fraction <= 1:
        raise ValueError(f"uniform_fraction must be in [0, 1], got {uniform_fraction}")
    if not variances or min(variances) <= 0:
        raise ValueError(f"variances must be positive, got {variances}")
    rng = np.random.default_rng(seed)
    centre, radius = body.centre, body.radius
    n_uniform = int(round(uniform_fraction * count))
    n_near = count - n_uniform
    near = np.zeros((0, 3))
    if n_near:
        points, _ = sample_dense(body, n_near, seed=int(rng.integers(2**31)))
        # sample_dense drops surface inside other parts, so it may return fewer points than asked for.
        pick = rng.choice(len(points), size=n_near, replace=len(points) < n_near)
        sigma = np.sqrt(np.asarray(variances, dtype=np.float64))[np.arange(n_near) % len(variances)] * radius
        near = points[pick] + rng.normal(size=(n_near, 3)) * sigma[:, None]
    uniform = centre + radius * rng.uniform(-1.0, 1.0, size=(n_uniform, 3))
    x = np.concatenate([near, uniform])
    distance, gradient = ExactDistance(body)(x)
    return Augmented(x=x, distance=distance, normal=gradient, weight=np.ones(count), source=np.arange(count))


def _local_pca(points: np.ndarray, neighbours: int) -> tuple[np.ndarray, np.ndarray]:
    """Eigenvalues (P, 3) ascending and eigenvectors (P, 3, 3) (columns) of each point's local covariance."""
    from scipy.spatial import cKDTree

    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"points must have shape (P, 3), got {points.shape}")
    if not 3 <= neighbours < len(points):
        raise ValueError(f"neighbours must be in 3..{len(points) - 1} for {len(points)} points, got {neighbours}")
    _, nearest = cKDTree(points).query(points, k=neighbours + 1, workers=-1)
    # ECoMaNN's covariance is of the vectors from the point to its K neighbours (the point itself excluded),
    # not about the neighbourhood's mean: on a curved surface the point is the centre that matters.
    offsets = points[nearest[:, 1:]] - points[:, None, :]  # (P, K, 3)
    covariance = np.einsum("pki,pkj->pij", offsets, offsets) / (neighbours - 1)  # (P, 3, 3)
    return np.linalg.eigh(covariance)


def pca_normals(points: np.ndarray, neighbours: int = ECOMANN_NEIGHBOURS,
                reference: np.ndarray | None = None) -> np.ndarray:
    """ECoMaNN's normals by local PCA (its method): the eigenvector of the smallest eigenvalue of the covariance of the
    K nearest neighbours.

    PCA gives each normal up to sign. ECoMaNN made neighbouring normal spaces agree by aligning them to each
    other; we take the sign from ``reference`` instead (the sampled surface normals), which also makes them
    point outwards.

    Args:
        points: (P, 3) surface points, metres.
        neighbours: K, the neighbourhood size.
        reference: optional (P, 3) outward normals; each PCA normal is flipped to agree with its reference.
    Returns:
        (P, 3) unit normals; their signs are arbitrary without ``reference``.
    """
    _, vectors = _local_pca(points, neighbours)
    normals = vectors[:, :, 0]
    if reference is not None:
        reference = np.asarray(reference, dtype=np.float64)
        if reference.shape != normals.shape:
            raise ValueError(f"reference must have shape {normals.shape}, got {reference.shape}")
        normals = np.where(np.einsum("ij,ij->i", normals, reference)[:, None] < 0, -normals, normals)
    return normals


def pca_step(points: np.ndarray, neighbours: int = ECOMANN_NEIGHBOURS) -> float:
    """ECoMaNN's augmentation step epsilon, metres: the square root of the mean tangent-space eigenvalue of the
    local covariances (the two largest of three), i.e. about the spacing of neighbouring points (authors' code)."""
    values, _ = _local_pca(points, neighbours)
    return float(np.sqrt(values[:, 1:].mean()))


def ecomann_samples(points: np.ndarray, normals: np.ndarray, step: float, count_levels: int = ECOMANN_LEVELS,
                    seed: int = 0) -> Augmented:
    """ECoMaNN's data (its method's data augmentation): the surface points (level 0) and copies moved along the normal
    by +-step * i, i = 1..count_levels, each labelled with its signed offset.

    A moved point is kept only where its nearest surface point is still the one it left, as in
    ``along_normals`` (ECoMaNN drops augmented points that land closer to other data, with a 10 % tolerance in
    the authors' code; the nearest-point test is the same idea without the tolerance). Unlike ReDSDF's
    augmentation every row weighs 1: ECoMaNN has no per-point weights.

    Args:
        points: (P, 3) surface points, metres.
        normals: (P, 3) unit outward normals (the sampled ones, or ``pca_normals(points, reference=...)``).
        step: epsilon, metres (``pca_step(points)`` gives ECoMaNN's choice).
        count_levels: N_aug, steps on each side of the surface.
        seed: unused: for a surface (codimension 1) the augmentation is deterministic, since ECoMaNN's random
            combinations of normal directions only arise for codimension > 1; kept so samplers are called alike.
    Returns:
        rows with target = signed offset (metres, positive outside), normal = the base point's normal,
        weight 1, source = index of the base point.
    """
    points = np.asarray(points, dtype=np.float64)
    normals = np.asarray(normals, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3 or normals.shape != points.shape:
        raise ValueError(f"points and normals must both have shape (P, 3), got {points.shape} and {normals.shape}")
    if not step > 0 or count_levels < 1:
        raise ValueError(f"need step > 0 metres and count_levels >= 1, got {step} and {count_levels}")
    levels = step * np.arange(-count_levels, count_levels + 1)  # exact negatives of each other: +-step * i
    rows = along_normals(points, normals, levels)
    return Augmented(x=rows.x, distance=rows.distance, normal=rows.normal, weight=np.ones(len(rows)),
                     source=rows.source)
