"""Surface points and normals: dense sampling of triangles and virtual depth cameras, on bodies with known surfaces."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from redsdf.errors import InputError
from redsdf.geometry.bodies import Body
from redsdf.data.surface import sample_dense, sample_sensor

RADIUS = 0.3
HALF = np.array([0.2, 0.15, 0.1])  # half extents of the test box, metres


def _sphere(subdivisions: int = 4) -> Body:
    return Body(name="sphere", parts=(trimesh.creation.icosphere(subdivisions=subdivisions, radius=RADIUS),))


def _box() -> Body:
    return Body(name="box", parts=(trimesh.creation.box(extents=2 * HALF),))


def _two_boxes() -> tuple[Body, list[tuple[np.ndarray, np.ndarray]]]:
    """Two overlapping boxes, and each as (centre, half extents)."""
    boxes = [(np.zeros(3), np.array([0.2, 0.2, 0.2])), (np.array([0.3, 0.0, 0.05]), np.array([0.2, 0.1, 0.1]))]
    parts = tuple(trimesh.creation.box(extents=2 * h, transform=trimesh.transformations.translation_matrix(c))
                  for c, h in boxes)
    return Body(name="two boxes", parts=parts), boxes


def _box_distance(points: np.ndarray, centre: np.ndarray, half: np.ndarray) -> np.ndarray:
    """(N,) exact signed distance to an axis-aligned box, metres, negative inside."""
    q = np.abs(points - centre) - half
    return np.linalg.norm(np.maximum(q, 0), axis=1) + np.minimum(q.max(axis=1), 0)


def _box_face_normals(points: np.ndarray) -> np.ndarray:
    """(N, 3) outward normal of the test box's face nearest to each point on its surface."""
    axis = np.argmax(np.abs(points) - HALF, axis=1)
    normals = np.zeros_like(points)
    rows = np.arange(len(points))
    normals[rows, axis] = np.sign(points[rows, axis])
    return normals


def _angles_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", a, b), -1.0, 1.0)))


def _worst(values: np.ndarray, points: np.ndarray) -> str:
    i = int(np.argmax(values))
    return f"worst {values[i]:.4g} at {points[i].round(4).tolist()}"


@pytest.fixture(scope="module")
def sphere_cloud():
    return sample_sensor(_sphere())


@pytest.fixture(scope="module")
def box_cloud():
    return sample_sensor(_box())


# --- dense sampling ------------------------------------------------------------------------------------------

def test_dense_points_lie_on_the_sphere():
    points, normals = sample_dense(_sphere(), 20000, seed=0)
    error = np.abs(np.linalg.norm(points, axis=1) - RADIUS)
    # Points lie on flat facets: at most the chord sag (0.34 mm at 4 subdivisions) inside the sphere.
    assert len(points) == 20000
    assert error.max() < 1e-3, _worst(error, points)


def test_dense_normals_are_the_radial_direction():
    # 6 subdivisions: facets tilt at most about 0.67 degrees (0.012) from the radial direction at their corners.
    points, normals = sample_dense(_sphere(subdivisions=6), 20000, seed=0)
    error = np.linalg.norm(normals - points / np.linalg.norm(points, axis=1, keepdims=True), axis=1)
    assert np.allclose(np.linalg.norm(normals, axis=1), 1.0, atol=1e-9)
    assert error.mean() < 1e-2, f"mean {error.mean():.4g}"
    assert error.max() < 2e-2, _worst(error, points)


def test_dense_normals_are_the_face_normals_of_the_coarse_sphere():
    body = _sphere()
    points, normals = sample_dense(body, 5000, seed=0)
    _, _, faces = trimesh.proximity.closest_point(body.parts[0], points)
    error = np.linalg.norm(normals - body.parts[0].face_normals[faces], axis=1)
    assert error.max() < 1e-9, _worst(error, points)


def test_dense_union_drops_surface_inside_the_other_part():
    body, boxes = _two_boxes()
    points, normals = sample_dense(body, 20000, seed=0)
    per_box = np.stack([_box_distance(points, c, h) for c, h in boxes], axis=1)  # (M, 2)
    assert per_box.max(axis=1).min() > -1e-5, "a point lies strictly inside the other box"
    assert np.abs(per_box.min(axis=1)).max() < 1e-6, "a point is off the surface"
    assert len(points) < 20000, "the covered faces were not dropped"
    for k in range(2):  # both parts keep their exposed surface
        assert (np.abs(per_box[:, k]) < 1e-6).sum() > 1000


# --- sensor route --------------------------------------------------------------------------------------------

def test_sensor_points_lie_on_the_sphere(sphere_cloud):
    points, normals = sphere_cloud
    error = np.abs(np.linalg.norm(points, axis=1) - RADIUS)
    assert points.shape == normals.shape and points.shape[1] == 3 and points.dtype == np.float64
    assert len(points) > 10000
    assert error.max() < 2e-3, _worst(error, points)


def test_sensor_normals_of_the_sphere_are_radial_and_outward(sphere_cloud):
    points, normals = sphere_cloud
    radial = points / np.linalg.norm(points, axis=1, keepdims=True)
    angle = _angles_deg(normals, radial)
    assert np.allclose(np.linalg.norm(normals, axis=1), 1.0, atol=1e-9)
    assert np.median(angle) < 3.0, f"median {np.median(angle):.3g} deg"
    assert np.percentile(angle, 99) < 15.0, f"99th percentile {np.percentile(angle, 99):.3g} deg"
    assert angle.max() < 90.0, _worst(angle, points)  # every normal points out


def test_sensor_points_lie_on_the_box(box_cloud):
    points, _ = box_cloud
    distance = np.abs(_box_distance(points, np.zeros(3), HALF))
    assert len(points) > 10000
    assert distance.max() < 1e-4, _worst(distance, points)


def test_sensor_normals_of_the_box_are_face_normals_and_outward(box_cloud):
    points, normals = box_cloud
    angle = _angles_deg(normals, _box_face_normals(points))
    within = (angle < 10.0).mean()
    assert within >= 0.99, f"only {within:.2%} of normals within 10 deg of their face's"
    # A step of 1 mm along every normal leaves the box.
    outside = _box_distance(points + 1e-3 * normals, np.zeros(3), HALF)
    assert outside.min() > 0, _worst(-outside, points)


def test_sensor_consistency_filter_removes_edge_normals(box_cloud):
    points, normals = sample_sensor(_box(), consistency_deg=180.0)  # filter off
    unfiltered = (_angles_deg(normals, _box_face_normals(points)) < 10.0).mean()
    assert unfiltered < 0.98, f"test box too easy: {unfiltered:.2%} good without the filter"
    assert len(box_cloud[0]) < len(points)


def test_sensor_is_deterministic_for_a_seed(box_cloud):
    points, normals = sample_sensor(_box(), seed=0)
    assert np.array_equal(points, box_cloud[0]) and np.array_equal(normals, box_cloud[1])
    other, _ = sample_sensor(_box(), views=3, resolution=64, seed=1)
    again, _ = sample_sensor(_box(), views=3, resolution=64, seed=2)
    assert other.shape != again.shape or not np.array_equal(other, again), "the seed does not move the cameras"


def test_sensor_more_views_cover_more():
    from scipy.spatial import cKDTree

    reference, _ = sample_dense(_box(), 20000, seed=0)
    coverage = []
    for views in (1, 3, 14):
        points, _ = sample_sensor(_box(), views=views, resolution=128)
        gap, _ = cKDTree(points).query(reference)
        coverage.append(float((gap < 0.015).mean()))  # pixel spacing is about 7 mm at 128 pixels
    assert coverage == sorted(coverage), f"coverage by 1, 3, 14 views: {coverage}"
    assert coverage[0] < 0.5, f"one view cannot see more than half a box, got {coverage[0]:.2%}"
    assert coverage[-1] > 0.99, f"14 views left {1 - coverage[-1]:.2%} of the box unseen"


def test_sensor_sees_only_the_outer_surface_of_a_union():
    body, boxes = _two_boxes()
    points, normals = sample_sensor(body, resolution=128)
    per_box = np.stack([_box_distance(points, c, h) for c, h in boxes], axis=1)
    assert per_box.max(axis=1).min() > -1e-5, "a point lies strictly inside the other box"
    assert np.abs(per_box.min(axis=1)).max() < 1e-4, "a point is off the surface"
    outside = np.min([_box_distance(points + 1e-3 * normals, c, h) for c, h in boxes], axis=0)
    assert outside.min() > 0, _worst(-outside, points)


def test_sensor_voxel_keeps_one_point_per_voxel_and_direction(box_cloud):
    voxel = 0.02
    points, normals = sample_sensor(_box(), voxel=voxel)
    axis = np.argmax(np.abs(normals), axis=1)
    direction = axis * np.sign(normals[np.arange(len(normals)), axis])
    keys = np.column_stack([np.floor(points / voxel), axis, direction])
    assert len(np.unique(keys, axis=0)) == len(points), "two points share a voxel and a direction"
    assert len(points) < len(box_cloud[0]) / 10
    from scipy.spatial import cKDTree

    gap, index = cKDTree(box_cloud[0]).query(points)
    assert gap.max() == 0 and np.array_equal(normals, box_cloud[1][index]), "representatives must be sensor points"


@pytest.mark.parametrize("kwargs", [dict(distance=0.1), dict(views=0), dict(fov_deg=180.0), dict(voxel=0.0)])
def test_sensor_rejects_bad_settings(kwargs):
    with pytest.raises(InputError, match=next(iter(kwargs))):
        sample_sensor(_box(), **kwargs)


def test_nested_pieces_of_one_mesh_become_parts_and_the_inner_surface_is_not_sampled(tmp_path):
    """Issue 9: a mesh file that holds a shell and a sphere nested inside it (as the human's legs do)."""
    from redsdf.geometry.bodies import load_mesh
    from redsdf.geometry.exact import ExactDistance

    shell = trimesh.creation.icosphere(subdivisions=3, radius=0.3)
    inner = trimesh.creation.icosphere(subdivisions=3, radius=0.1)
    path = tmp_path / "nested.ply"
    trimesh.util.concatenate([shell, inner]).export(path)
    body = load_mesh(path)
    assert len(body.parts) == 2 and all(p.is_watertight for p in body.parts)
    points, _ = sample_dense(body, 5000, seed=0)
    radius = np.linalg.norm(points, axis=1)
    assert radius.min() > 0.29, "points on the hidden inner sphere were sampled"
    # Between the two spheres the point is inside the body; one part holding both would call it outside.
    distance, _ = ExactDistance(body)(np.array([[0.2, 0.0, 0.0]]))
    assert distance[0] == pytest.approx(-0.1, abs=3e-3)
