"""Level sets of a distance field: the field on many points in chunks, marching-cubes meshes, Newton-projected
point clouds, and their PLY files. Numerics only: the pictures of them are ``redsdf.evaluation.pictures``."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import trimesh

from redsdf.atomic import atomic_path
from redsdf.errors import InputError, RedsdfError
from redsdf.model.field import Field

# Points per field call: a 65536 x 3 float32 batch and its autograd graph stay in the tens of megabytes
# for a small MLP, whatever the grid size.
CHUNK = 65536
# A Newton-projected point counts as on the level set within this distance (metres): 1 mm, well below
# the errors a learned field makes, well above float32 round-off at robot scale.
LEVEL_TOLERANCE = 1e-3
# Gradient norms below this (1/1) would throw a Newton step across the scene; such points are dropped.
_MIN_GRADIENT = 1e-6
_FAR = 1e6  # metres: a Newton step that lands further from the origin has diverged


def evaluate(field: Field, points: np.ndarray, q=None, chunk: int = CHUNK) -> tuple[np.ndarray, np.ndarray]:
    """Distance and gradient at many points, ``chunk`` points per field call so memory stays bounded.

    Args:
        field: any Field.
        points: (N, 3) float metres in the body's base frame.
        q: (dof,) configuration for all points, or None for a static body.
        chunk: points per call.
    Returns:
        distance (N,) float64 metres, positive outside, and gradient (N, 3) float64.
    """
    points = np.asarray(points, dtype=np.float32)
    distances, gradients = [], []
    for start in range(0, len(points), chunk):
        d, g = field.distance(points[start:start + chunk], q)
        distances.append(np.asarray(d, dtype=np.float64))
        gradients.append(np.asarray(g, dtype=np.float64))
    if not distances:
        return np.zeros(0), np.zeros((0, 3))
    return np.concatenate(distances), np.concatenate(gradients)


def evaluate_distance(field: Field, points: np.ndarray, q=None, chunk: int = CHUNK) -> np.ndarray:
    """Distance alone (N,) float64 metres at many points (N, 3), ``chunk`` points per call: grids need no gradient."""
    points = np.asarray(points, dtype=np.float32)
    parts = [np.asarray(field.distance_only(points[s:s + chunk], q), dtype=np.float64)
             for s in range(0, len(points), chunk)]
    return np.concatenate(parts) if parts else np.zeros(0)


def _check_region(centre, radius: float) -> np.ndarray:
    """centre as a (3,) float64 array; raises InputError for a bad centre or a non-positive radius."""
    centre = np.asarray(centre, dtype=np.float64)
    if centre.shape != (3,) or not np.isfinite(centre).all():
        raise InputError(f"centre must be 3 finite coordinates in metres, got {centre.tolist()}")
    if not np.isfinite(radius) or radius <= 0:
        raise InputError(f"radius must be a positive number of metres, got {radius}")
    return centre


def level_set_mesh(field: Field, centre, radius: float, q=None, level: float = 0.0, resolution: int = 128,
                   padding: float = 1.1, chunk: int = CHUNK) -> trimesh.Trimesh:
    """The ``level`` isosurface of the field by marching cubes on a cubic grid.

    Args:
        field: the distance field.
        centre: (3,) metres, base frame: centre of the grid.
        radius: metres; the grid spans centre +- padding * radius on each axis.
        q: (dof,) configuration, or None for a static body.
        level: distance of the isosurface in metres (0 is the learned surface).
        resolution: grid points per axis.
        padding: grid half-side over radius; above 1 so that the surface does not touch the grid's faces.
        chunk: points per field call.
    Returns:
        the mesh, vertices (V, 3) float64 metres in the base frame, faces wound outwards (towards larger distance).
    Raises:
        RedsdfError if the field never crosses ``level`` on the grid.
    """
    from skimage.measure import marching_cubes

    centre = _check_region(centre, radius)
    if resolution < 2:
        raise InputError(f"resolution must be at least 2 grid points per axis, got {resolution}")
    half = padding * radius
    axis = np.linspace(-half, half, resolution)
    grid = np.stack(np.meshgrid(axis, axis, axis, indexing="ij"), axis=-1).reshape(-1, 3) + centre  # (R^3, 3)
    volume = evaluate_distance(field, grid, q, chunk).reshape(resolution, resolution, resolution)
    low, high = float(volume.min()), float(volume.max())
    if not low < level < high:
        raise RedsdfError(f"level {level:g} m is not crossed on the {resolution}^3 grid of half-side {half:g} m "
                          f"around {np.round(centre, 4).tolist()}: the distance there runs from {low:.4g} to "
                          f"{high:.4g} m; pick a level in that range or a larger padding")
    step = axis[1] - axis[0]
    vertices, faces, _, _ = marching_cubes(volume, level=level, spacing=(step, step, step))
    # scikit-image's default gradient_direction="descent" winds faces so that their normals point towards
    # larger values: outwards for a field that is positive outside, so the winding is kept as it comes.
    return trimesh.Trimesh(vertices=vertices + (centre - half), faces=faces, process=True)


def save_mesh_ply(mesh: trimesh.Trimesh, path: str | os.PathLike) -> Path:
    """Write a mesh as binary PLY through a temporary name; vertices stay in metres, base frame."""
    path = Path(path)
    with atomic_path(path) as tmp:
        tmp.write_bytes(mesh.export(file_type="ply"))
    return path


def project_to_level(field: Field, points: np.ndarray, q=None, level: float = 0.0, iterations: int = 8,
                     chunk: int = CHUNK) -> tuple[np.ndarray, np.ndarray]:
    """Newton steps x <- x - (d(x) - level) g / |g|^2 towards the ``level`` isosurface.

    Args:
        field: the distance field.
        points: (N, 3) metres, base frame: starting points.
        q: (dof,) configuration, or None for a static body.
        level: target distance in metres.
        iterations: Newton steps; an exact SDF needs one, a learned field a few.
    Returns:
        the moved points (N, 3) float64 metres, and their final residual d(x) - level (N,) metres
        (NaN where the gradient vanished or a step threw the point beyond 1000 km, and it was given up).
    """
    x = np.asarray(points, dtype=np.float64).copy()
    alive = np.ones(len(x), dtype=bool)
    for _ in range(iterations):
        d, g = evaluate(field, x[alive], q, chunk)
        norm2 = np.einsum("ij,ij->i", g, g)
        flat = norm2 < _MIN_GRADIENT ** 2
        step = ((d - level) / np.where(flat, 1.0, norm2))[:, None] * g
        x[alive] -= np.where(flat[:, None], 0.0, step)
        # A huge step (tiny gradient of a learned field) throws a point away for good, and far enough
        # it overflows float32, which the field rejects: give such points up.
        lost = flat | ~(np.abs(x[alive]) < _FAR).all(axis=1)
        alive[np.flatnonzero(alive)[lost]] = False
    residual = np.full(len(x), np.nan)
    residual[alive] = evaluate_distance(field, x[alive], q, chunk) - level
    return x, residual


def level_set_points(field: Field, centre, radius: float, q=None, level: float = 0.2, count: int = 20000,
                     seed: int = 0, iterations: int = 8, tolerance: float = LEVEL_TOLERANCE,
                     chunk: int = CHUNK) -> np.ndarray:
    """Points on the ``level`` isosurface: uniform samples in a cube, projected by Newton steps.

    This is the paper's Fig. 1 point cloud of the 20 cm level set.

    Args:
        field: the distance field.
        centre: (3,) metres, base frame.
        radius: metres; samples are drawn in the cube centre +- 1.2 * (radius + level).
        q: (dof,) configuration, or None for a static body.
        level: distance of the isosurface in metres.
        count: points sampled; those that do not converge are dropped.
        seed: seed of the sampler.
        iterations: Newton steps.
        tolerance: a point is kept if |d(x) - level| < tolerance metres.
    Returns:
        (M, 3) float64 metres, base frame, M <= count.
    Raises:
        RedsdfError if no point reaches the level.
    """
    centre = _check_region(centre, radius)
    if count < 1:
        raise InputError(f"count must be a positive number of points, got {count}")
    # A negative level lies inside the bounding sphere: the radius alone bounds the sampling cube then.
    half = 1.2 * (radius + max(level, 0.0))
    start = np.random.default_rng(seed).uniform(-half, half, size=(count, 3)) + centre
    points, residual = project_to_level(field, start, q, level, iterations, chunk)
    keep = np.abs(residual) < tolerance  # NaN residuals compare False: dropped
    if not keep.any():
        raise RedsdfError(f"no point reached the {level:g} m level set within {tolerance:g} m after {iterations} "
                          f"Newton steps from {count} samples; the field may not cross this level near the body")
    return points[keep]


def save_points_ply(points: np.ndarray, path: str | os.PathLike) -> Path:
    """Write (N, 3) points (metres, base frame) as a PLY point cloud through a temporary name."""
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise InputError(f"points must have shape (N, 3), got {points.shape}")
    path = Path(path)
    with atomic_path(path) as tmp:
        tmp.write_bytes(trimesh.PointCloud(points).export(file_type="ply"))
    return path
