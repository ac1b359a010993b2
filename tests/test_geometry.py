"""Exact signed distance on bodies whose field is known: sphere, boxes, unions, open parts and the demo table."""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
import trimesh

from redsdf.errors import InputError, MeshError
from redsdf.geometry.bodies import Body, clean_part, demo_body, load_mesh
from redsdf.geometry.exact import ExactDistance, signed_distance

# ExactDistance queries Open3D in float32: closest points carry ~1e-7 m of rounding at these sizes, so 1e-5 m
# leaves two orders of magnitude for the analytic comparisons, and signs are only judged 1e-6 m off the surface.
VALUE_TOL = 1e-5
SIGN_MARGIN = 1e-6
# Open3D ranks candidate closest points by float32 distances, which carry ~DELTA of rounding at these coordinates
# (float32 spacing at 0.5 m). Of two candidates within DELTA it may return the farther one, up to
# sqrt(2 * d * DELTA) sideways of the true closest point at distance d: the distance is still right to DELTA, but
# the gradient direction x - closest turns by up to sqrt(2 * DELTA / d) rad (1e-2 at 1 mm, 1e-3 at 10 cm; the
# worst tie seen in these tests was 0.4 DELTA). Gradients are checked against that bound, 1 mm or more off the surface.
DELTA = float(np.spacing(np.float32(0.5)))
GRADIENT_MIN_DISTANCE = 1e-3


# ---------------------------------------------------------------- helpers


def _assert_close(actual, expected, tol, x, what):
    """Fail with the largest error, the point where it occurs and how many points are off."""
    actual, expected = np.asarray(actual, float), np.asarray(expected, float)
    err = np.abs(actual - expected)
    if err.ndim > 1:
        err = err.max(axis=1)
    tol = np.broadcast_to(np.asarray(tol, float), err.shape)  # a scalar, or one tolerance per point
    if err.size == 0 or (err <= tol).all():
        return
    i = int(np.argmax(err - tol))
    raise AssertionError(f"{what}: error {err[i]:.3g} > {tol[i]:.3g} at x={np.round(x[i], 6).tolist()} "
                         f"(got {np.round(actual[i], 8).tolist()}, expected {np.round(expected[i], 8).tolist()}); "
                         f"max error {err.max():.3g}; {int((err > tol).sum())} of {err.size} points over tolerance")


def _assert_sign(d, expected, x, what, margin=SIGN_MARGIN):
    """Fail where d and the expected signed distance disagree in sign, more than ``margin`` from the surface."""
    judged = np.abs(expected) > margin
    wrong = judged & ((d < 0) != (expected < 0))
    if wrong.any():
        i = int(np.flatnonzero(wrong)[0])
        raise AssertionError(f"{what}: wrong sign at {int(wrong.sum())} of {int(judged.sum())} points, "
                             f"e.g. x={np.round(x[i], 6).tolist()}: got d={d[i]:.6g}, expected {expected[i]:.6g}")


def _assert_gradient(gradient, expected, distance, x, what):
    """Compare (N, 3) gradients componentwise within the float32 tie bound at each point's distance (N,)."""
    tol = 1e-4 + np.sqrt(2 * DELTA / np.abs(distance))
    _assert_close(gradient, expected, tol, x, what)
    _assert_close(np.linalg.norm(gradient, axis=1), np.ones(len(gradient)), 1e-9, x, f"{what}: |gradient|")


def _box_sdf(x, half):
    """Analytic signed distance (N,) to an axis-aligned box centred at the origin, and a (N,) mask of points
    where it is differentiable with margin: everywhere outside; inside, where the nearest face is unique by
    1e-4 m (finite differences of 1e-6 m then never straddle the kink)."""
    q = np.abs(x) - half
    outside = np.linalg.norm(np.maximum(q, 0), axis=1)
    inside = np.minimum(q.max(axis=1), 0)
    top = np.sort(q, axis=1)
    smooth = (top[:, 2] > 0) | (top[:, 2] - top[:, 1] > 1e-4)
    return outside + inside, smooth


def _finite_difference(f, x, step=1e-6):
    """(N, 3) central differences of a float64 scalar field f: (N, 3) -> (N,)."""
    return np.stack([(f(x + step * e) - f(x - step * e)) / (2 * step) for e in np.eye(3)], axis=1)


def _near_features(mesh, n, rng, lo=1e-5, hi=1e-2):
    """(2n, 3) points scattered around the mesh's edges and vertices at log-uniform distances in [lo, hi] m:
    the places where the closest point is an edge or a vertex and a face-normal sign test can fail."""
    edges = mesh.edges_unique
    k = rng.integers(0, len(edges), n)
    t = rng.uniform(0, 1, (n, 1))
    on_edges = mesh.vertices[edges[k, 0]] * (1 - t) + mesh.vertices[edges[k, 1]] * t
    on_vertices = mesh.vertices[rng.integers(0, len(mesh.vertices), n)]
    base = np.concatenate([on_edges, on_vertices])
    offsets = rng.normal(size=base.shape)
    offsets *= (10 ** rng.uniform(np.log10(lo), np.log10(hi), len(base)) / np.linalg.norm(offsets, axis=1))[:, None]
    return base + offsets


def _brute_force_distance(mesh, x):
    """(N,) unsigned distance from x to the mesh, float64, one triangle at a time: slow and obviously right."""
    best = np.full(len(x), np.inf)
    for triangle in mesh.triangles:
        closest = trimesh.triangles.closest_point(np.repeat(triangle[None], len(x), axis=0), x)
        best = np.minimum(best, np.linalg.norm(x - closest, axis=1))
    return best


def _half_extents(body):
    """Half extents of a one-part box body centred at the origin (the conftest fixture)."""
    lo, hi = body.bounds
    assert np.allclose(lo, -hi), f"the box fixture must be centred at the origin, bounds {body.bounds.tolist()}"
    return hi


def _to_local(x, transform):
    """Points (N, 3) from the world frame into the frame of a (4, 4) pose."""
    return (x - transform[:3, 3]) @ transform[:3, :3]


# ---------------------------------------------------------------- sphere


def _icosphere():
    return trimesh.creation.icosphere(subdivisions=5, radius=0.5)


def test_sphere_distance_matches_radius_within_faceting_error():
    mesh = _icosphere()
    # Vertices lie on the sphere and faces inside it, down to the inscribed radius: every point's distance to
    # the mesh is within (0.5 - inscribed) of |x| - 0.5, inside and outside.
    inscribed = np.einsum("ij,ij->i", mesh.triangles_center, mesh.face_normals).min()
    bound = 0.5 - inscribed + VALUE_TOL / 10
    assert bound < 2e-4, f"faceting bound {bound:.3g} m: the icosphere is coarser than expected"
    rng = np.random.default_rng(0)
    shell = rng.normal(size=(20000, 3))
    shell *= (rng.uniform(0.45, 0.55, len(shell)) / np.linalg.norm(shell, axis=1))[:, None]
    x = np.concatenate([rng.uniform(-2, 2, (40000, 3)), shell])
    d, _ = ExactDistance(Body("sphere", (mesh,)))(x)
    expected = np.linalg.norm(x, axis=1) - 0.5
    _assert_close(d, expected, bound, x, "sphere distance")
    _assert_sign(d, expected, x, "sphere sign", margin=bound)
    assert (d < 0).sum() > 1000 and (d > 0).sum() > 1000, "the sample must hold points inside and outside"


def test_sphere_gradient_is_radial_within_facet_angle():
    mesh = _icosphere()
    # The exact gradient of a faceted sphere is a face normal (or a direction from an edge or vertex), not x/|x|.
    # For a closest point c inside face f, x - c is along its normal n, so the angle between the gradient and x
    # is asin(|t| / |x|), t the part of c across n: |t| <= 0.5 sin(cone), cone the largest angle between a face
    # normal and its vertices (1.37 deg here, so a flat 1 deg bound would fail on a correct implementation).
    cone = np.arccos(np.clip(np.einsum("fkj,fj->fk", mesh.vertices[mesh.faces] / 0.5, mesh.face_normals), -1, 1)).max()
    rng = np.random.default_rng(1)
    x = np.concatenate([rng.uniform(-2, 2, (30000, 3)), rng.uniform(-0.5, 0.5, (30000, 3))])
    r = np.linalg.norm(x, axis=1)
    d, gradient = ExactDistance(Body("sphere", (mesh,)))(x)
    judged = (np.abs(d) > 0.01) & (r > 0.1)
    x, r, gradient = x[judged], r[judged], gradient[judged]
    bound = np.arcsin(np.minimum(1, 0.5 * np.sin(cone) / np.minimum(r, 0.5))) + np.radians(0.01)
    angle = np.arccos(np.clip(np.einsum("ij,ij->i", gradient, x / r[:, None]), -1, 1))
    excess = angle - bound
    i = int(np.argmax(excess))
    assert excess[i] <= 0, (f"sphere gradient: {np.degrees(angle[i]):.3f} deg from x/|x| > bound "
                            f"{np.degrees(bound[i]):.3f} deg at x={np.round(x[i], 5).tolist()}; "
                            f"{int((excess > 0).sum())} of {len(x)} points over")
    assert np.degrees(angle.max()) < 3.5, f"largest angle {np.degrees(angle.max()):.2f} deg"


# ---------------------------------------------------------------- box


def test_box_matches_analytic_sdf_including_edges_and_corners(box_body):
    half = _half_extents(box_body)
    rng = np.random.default_rng(2)
    # Points just outside and just inside every vertex and along every edge, at fixed offsets, plus random ones.
    signs = np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1])).reshape(3, -1).T  # (8, 3) corner signs
    exact = []
    for eps in (1e-2, 1e-3, 1e-4, 1e-5, -1e-5, -1e-4, -1e-3):
        exact.append(signs * (half + eps))  # outside (inside for eps < 0) along the corner diagonal
        for axis in range(3):
            edge = signs * (half + eps)
            edge[:, axis] = signs[:, axis] * half[axis] * 0.3  # along the edge parallel to this axis
            exact.append(edge)
    x = np.concatenate([*exact, _near_features(box_body.parts[0], 30000, rng),
                        rng.uniform(-2 * half, 2 * half, (20000, 3))])
    d, _ = ExactDistance(box_body)(x)
    expected, _ = _box_sdf(x, half)
    _assert_close(d, expected, VALUE_TOL, x, "box distance")
    _assert_sign(d, expected, x, "box sign")


def test_box_gradient_matches_finite_differences(box_body):
    half = _half_extents(box_body)
    rng = np.random.default_rng(3)
    x = np.concatenate([rng.uniform(-2 * half, 2 * half, (20000, 3)),
                        _near_features(box_body.parts[0], 10000, rng, lo=1e-3, hi=3e-2)])
    d, gradient = ExactDistance(box_body)(x)
    _, smooth = _box_sdf(x, half)
    judged = smooth & (np.abs(d) > GRADIENT_MIN_DISTANCE)
    assert judged.sum() > 20000, f"only {judged.sum()} points judged"
    expected = _finite_difference(lambda p: _box_sdf(p, half)[0], x[judged])
    _assert_gradient(gradient[judged], expected, d[judged], x[judged], "box gradient vs finite differences")


def _tetrahedron():
    # Dihedral angles of 70.5 deg: outside an edge, x - closest can make an obtuse angle with the normal of the
    # face that holds the closest point, so the sign from that face normal is wrong; pseudo-normals are not.
    vertices = np.array([[1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]], float) * 0.1
    mesh = trimesh.Trimesh(vertices, [[0, 1, 2], [0, 3, 1], [0, 2, 3], [1, 3, 2]], process=False)
    trimesh.repair.fix_normals(mesh)
    return mesh


def _inside_tetrahedron(x):
    # Convex: inside iff below every face plane (exact, unlike ray tests this close to the surface).
    mesh = _tetrahedron()
    return (np.einsum("nfk,fk->nf", x[:, None] - mesh.triangles[None, :, 0], mesh.face_normals) < 0).all(axis=1)


def _l_prism():
    # Two reflex (concave) edges and their vertices: an L of 0.3 x 0.25 m, 0.08 m thick.
    from shapely.geometry import Polygon

    outline = Polygon([(0, 0), (0.3, 0), (0.3, 0.1), (0.1, 0.1), (0.1, 0.25), (0, 0.25)])
    return trimesh.creation.extrude_polygon(outline, 0.08)


def _inside_l_prism(x):
    # The L is the union of two boxes.
    return (np.all((x > 0) & (x < [0.3, 0.1, 0.08]), axis=1)) | (np.all((x > 0) & (x < [0.1, 0.25, 0.08]), axis=1))


@pytest.mark.parametrize("build, contains", [(_tetrahedron, _inside_tetrahedron), (_l_prism, _inside_l_prism)],
                         ids=["tetrahedron", "l_prism"])
def test_sign_on_sharp_and_concave_features_matches_brute_force(build, contains):
    mesh = build()
    assert mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > 0, "test mesh must be closed, outward"
    rng = np.random.default_rng(4)
    lo, hi = mesh.bounds
    x = np.concatenate([_near_features(mesh, 8000, rng), rng.uniform(lo - 0.05, hi + 0.05, (4000, 3))])
    unsigned = _brute_force_distance(mesh, x)
    expected = np.where(contains(x), -unsigned, unsigned)
    d, _ = ExactDistance(Body(build.__name__, (mesh,)))(x)
    _assert_close(d, expected, VALUE_TOL, x, f"{build.__name__} distance vs brute force")
    _assert_sign(d, expected, x, f"{build.__name__} sign vs brute force")


def test_tetrahedron_points_defeat_a_face_normal_sign_test():
    """The points of the test above do reach the case pseudo-normals exist for: signing them by the normal of
    (one) nearest face gets some wrong, so that test would catch a plain face-normal sign."""
    mesh = _tetrahedron()
    rng = np.random.default_rng(4)
    x = _near_features(mesh, 8000, rng)
    distances = np.stack([np.linalg.norm(x - trimesh.triangles.closest_point(np.repeat(t[None], len(x), 0), x), axis=1)
                          for t in mesh.triangles], axis=1)
    nearest = np.argmin(distances, axis=1)
    closest = trimesh.triangles.closest_point(mesh.triangles[nearest], x)
    face_sign_inside = np.einsum("ij,ij->i", x - closest, mesh.face_normals[nearest]) < 0
    truth_inside = _inside_tetrahedron(x)
    judged = distances.min(axis=1) > SIGN_MARGIN
    assert (judged & (face_sign_inside != truth_inside)).sum() > 100, "face-normal signs should fail here"


# ---------------------------------------------------------------- unions, open parts, poses


def _two_boxes():
    """Two overlapping boxes, the second turned 25 deg about z, and each one's (pose, half extents)."""
    boxes = [(np.eye(4), np.array([0.2, 0.1, 0.05])),
             (trimesh.transformations.rotation_matrix(np.radians(25), [0, 0, 1], point=[0, 0, 0]) @
              trimesh.transformations.translation_matrix([0.1, 0.05, 0.03]), np.array([0.1, 0.08, 0.06]))]
    parts = tuple(trimesh.creation.box(extents=2 * h, transform=pose) for pose, h in boxes)
    return Body("two boxes", parts), boxes


def test_union_of_overlapping_boxes_is_min_over_parts():
    body, boxes = _two_boxes()
    rng = np.random.default_rng(5)
    lo, hi = body.bounds
    x = np.concatenate([rng.uniform(lo - 0.1, hi + 0.1, (30000, 3)),
                        *(_near_features(p, 5000, rng) for p in body.parts),
                        *(trimesh.sample.sample_surface(p, 5000, seed=6)[0] + rng.normal(0, 3e-3, (5000, 3))
                          for p in body.parts)])
    per_part = [_box_sdf(_to_local(x, pose), h) for pose, h in boxes]
    expected = np.minimum(per_part[0][0], per_part[1][0])
    d, gradient = ExactDistance(body)(x)
    outside = expected > 0
    # Outside, min over parts is the exact distance to the union; inside it is the promise of the docstring
    # (minus the largest penetration depth), which is not the distance to the union's boundary in the overlap.
    _assert_close(d[outside], expected[outside], VALUE_TOL, x[outside], "union distance outside")
    _assert_close(d[~outside], expected[~outside], VALUE_TOL, x[~outside], "union distance inside (min over parts)")
    overlap = (per_part[0][0] < -SIGN_MARGIN) & (per_part[1][0] < -SIGN_MARGIN)
    assert overlap.sum() > 1000, f"only {overlap.sum()} points in the overlap"
    assert (d[overlap] < 0).all(), (f"union sign in the overlap: {int((d[overlap] >= 0).sum())} points not inside, "
                                    f"e.g. x={x[overlap][np.argmax(d[overlap])].tolist()}")
    _assert_sign(d, expected, x, "union sign")

    def union_sdf(p):
        return np.minimum(*(_box_sdf(_to_local(p, pose), h)[0] for pose, h in boxes))

    smooth = per_part[0][1] & per_part[1][1] & (np.abs(per_part[0][0] - per_part[1][0]) > 1e-4)
    judged = smooth & (np.abs(d) > GRADIENT_MIN_DISTANCE)
    _assert_gradient(gradient[judged], _finite_difference(union_sdf, x[judged]), d[judged], x[judged],
                     "union gradient vs finite differences")


def _open_box(half, removed_axis, removed_side, pose):
    """A box with the two triangles of one face removed, built as a Trimesh directly: clean_part would close
    this square hole, and then the ray-parity fallback of open parts would not be used."""
    box = trimesh.creation.box(extents=2 * half)
    keep = ~(box.face_normals[:, removed_axis] * removed_side > 0.9)
    return trimesh.Trimesh(box.vertices, box.faces[keep], process=False).apply_transform(pose)


def _distance_to_face(x, half, axis, side):
    """(N,) distance from local points to the rectangle of the box face at x[axis] = side * half[axis]."""
    q = np.maximum(np.abs(x) - half, 0)
    q[:, axis] = x[:, axis] - side * half[axis]
    return np.linalg.norm(q, axis=1)


@pytest.mark.parametrize("pose_name", ["aligned", "turned"])
@pytest.mark.parametrize("axis, side", [(0, -1), (0, 1), (1, -1), (1, 1), (2, -1), (2, 1)],
                         ids=["-x", "+x", "-y", "+y", "-z", "+z"])
def test_open_part_sign_away_from_the_hole(axis, side, pose_name):
    half = np.array([0.2, 0.1, 0.05])
    # Turned, the part's bounding box holds outside points too, and they reach the open-part sign test.
    pose = np.eye(4) if pose_name == "aligned" else trimesh.transformations.euler_matrix(0.3, -0.5, 0.7)
    mesh = _open_box(half, axis, side, pose)
    assert not mesh.is_watertight, "the part must stay open so that the ray-parity fallback is used"
    body = Body("open box", (mesh,))
    rng = np.random.default_rng(7)
    lo, hi = mesh.bounds
    x = rng.uniform(lo, hi, (20000, 3))
    local = _to_local(x, pose)
    expected, _ = _box_sdf(local, half)
    to_hole = _distance_to_face(local, half, axis, side)
    # "Away from the hole": 8 cm or more from the missing face (faces are 10 to 40 cm across), 5 mm off the surface.
    far = (to_hole > 0.08) & (np.abs(expected) > 5e-3)
    assert far.sum() > 1000, f"only {far.sum()} points judged"
    d, _ = ExactDistance(body)(x)
    _assert_sign(d[far], expected[far], x[far], f"open box without its {'-+'[side > 0]}{'xyz'[axis]} face, sign")
    # The unsigned distance is exact wherever the hole is farther than the closed box's surface.
    unaffected = to_hole > np.abs(expected) + 1e-3
    _assert_close(np.abs(d[unaffected]), np.abs(expected[unaffected]), VALUE_TOL, x[unaffected],
                  "open box unsigned distance")


def test_clean_part_closes_a_box_with_one_face_missing():
    half = np.array([0.2, 0.1, 0.05])
    mesh = clean_part(_open_box(half, 0, 1, np.eye(4)))
    assert mesh.is_watertight and mesh.is_winding_consistent, "clean_part should fill a square hole"
    rng = np.random.default_rng(8)
    x = np.concatenate([rng.uniform(-2 * half, 2 * half, (10000, 3)), _near_features(mesh, 5000, rng)])
    d, _ = ExactDistance(Body("closed box", (mesh,)))(x)
    expected, _ = _box_sdf(x, half)
    _assert_close(d, expected, VALUE_TOL, x, "repaired box distance")
    _assert_sign(d, expected, x, "repaired box sign")


def test_turned_and_shifted_box_matches_analytic_sdf_in_its_frame():
    half = np.array([0.2, 0.1, 0.05])
    pose = trimesh.transformations.euler_matrix(0.4, -0.9, 1.3)
    pose[:3, 3] = [0.3, -0.2, 0.5]
    mesh = trimesh.creation.box(extents=2 * half, transform=pose)
    rng = np.random.default_rng(9)
    x = np.concatenate([_to_local(rng.uniform(-2 * half, 2 * half, (20000, 3)), np.linalg.inv(pose)),
                        _near_features(mesh, 10000, rng)])
    d, gradient = ExactDistance(Body("turned box", (mesh,)))(x)
    local = _to_local(x, pose)
    expected, smooth = _box_sdf(local, half)
    _assert_close(d, expected, VALUE_TOL, x, "turned box distance")
    _assert_sign(d, expected, x, "turned box sign")
    judged = smooth & (np.abs(d) > GRADIENT_MIN_DISTANCE)
    expected_gradient = _finite_difference(lambda p: _box_sdf(p, half)[0], local[judged]) @ pose[:3, :3].T
    _assert_gradient(gradient[judged], expected_gradient, d[judged], x[judged], "turned box gradient (world frame)")


def test_batch_equals_loop_over_single_points():
    body, _ = _two_boxes()
    rng = np.random.default_rng(10)
    lo, hi = body.bounds
    x = rng.uniform(lo - 0.05, hi + 0.05, (40, 3))
    exact = ExactDistance(body)
    d, gradient = exact(x)
    single = [exact(p[None]) for p in x]
    _assert_close(d, np.concatenate([s[0] for s in single]), 0.0, x, "batched vs single-point distance")
    _assert_close(gradient, np.concatenate([s[1] for s in single]), 0.0, x, "batched vs single-point gradient")
    functional = signed_distance(body, x)
    _assert_close(functional[0], d, 0.0, x, "signed_distance vs ExactDistance")
    empty_d, empty_gradient = exact(np.zeros((0, 3)))
    assert empty_d.shape == (0,) and empty_gradient.shape == (0, 3), f"{empty_d.shape}, {empty_gradient.shape}"


# ---------------------------------------------------------------- errors


@pytest.mark.parametrize("x, words", [
    (np.zeros((5, 2)), ["(N, 3)", "(5, 2)"]),
    (np.zeros(3), ["(N, 3)", "(3,)"]),
    (np.zeros((2, 3, 3)), ["(N, 3)", "(2, 3, 3)"]),
    (np.array([[0.0, 0.0, 0.0], [0.1, np.nan, 0.0]]), ["NaN", "row 1"]),
    (np.array([[np.inf, 0.0, 0.0]]), ["infinite", "row 0"]),
    (np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, -np.inf, 0.0]]), ["infinite", "row 2"]),
], ids=["N_by_2", "flat", "three_dims", "nan", "inf", "minus_inf"])
def test_bad_points_raise_input_error(box_body, x, words):
    with pytest.raises(InputError) as caught:
        ExactDistance(box_body)(x)
    message = str(caught.value)
    assert "\n" not in message, f"message must be one line: {message!r}"
    missing = [w for w in words if w not in message]
    assert not missing, f"message {message!r} should name {missing}"


def _write(path: Path, content: bytes) -> Path:
    path.write_bytes(content)
    return path


_VERTEX_ONLY_PLY = (b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n"
                    b"end_header\n0 0 0\n1 0 0\n0 1 0\n")


@pytest.mark.parametrize("make, words", [
    (lambda d: d / "missing.stl", ["not found", "missing.stl"]),
    (lambda d: _write(d / "empty.stl", b""), ["empty", "empty.stl"]),
    (lambda d: _write(d / "garbage.stl", np.random.default_rng(0).bytes(300)), ["garbage.stl"]),
    (lambda d: _write(d / "garbage.ply", np.random.default_rng(1).bytes(300)), ["garbage.ply"]),
    (lambda d: _write(d / "points.ply", _VERTEX_ONLY_PLY), ["no faces", "points.ply"]),
    (lambda d: _write(d / "points.obj", b"v 0 0 0\nv 1 0 0\nv 0 1 0\n"), ["no faces", "points.obj"]),
], ids=["missing", "empty", "garbage_stl", "garbage_ply", "vertices_only_ply", "vertices_only_obj"])
def test_load_mesh_errors(tmp_path, make, words):
    path = make(tmp_path)
    with pytest.raises(MeshError) as caught:
        load_mesh(path)
    message = str(caught.value)
    assert "\n" not in message, f"message must be one line: {message!r}"
    missing = [w for w in words if w not in message]
    assert not missing, f"message {message!r} should name {missing}"


def test_load_mesh_reads_a_box_back(tmp_path):
    half = np.array([0.2, 0.1, 0.05])
    path = tmp_path / "box.stl"
    trimesh.creation.box(extents=2 * half).export(path)  # STL splits every vertex per face: clean_part merges
    body = load_mesh(path)
    assert body.name == "box" and len(body.parts) == 1, f"{body.name}, {len(body.parts)} parts"
    assert body.parts[0].is_watertight, "an STL box must come back watertight"
    x = np.random.default_rng(11).uniform(-2 * half, 2 * half, (5000, 3))
    d, _ = ExactDistance(body)(x)
    _assert_close(d, _box_sdf(x, half)[0], VALUE_TOL, x, "box read from STL")


# ---------------------------------------------------------------- demo table


def _table_boxes():
    """The table's five visuals from pybullet_data's URDF as (centre (3,), half extents (3,)), metres: each is
    table.obj (a unit cube, checked here) scaled and shifted, with no rotation."""
    import pybullet_data

    folder = Path(pybullet_data.getDataPath()) / "table"
    cube = trimesh.load(folder / "table.obj", force="mesh")
    assert np.allclose(cube.bounds, [[-0.5] * 3, [0.5] * 3]), f"table.obj is not a unit cube: {cube.bounds}"
    boxes = []
    for visual in ET.parse(folder / "table.urdf").getroot().iter("visual"):
        origin = visual.find("origin")
        assert origin.get("rpy", "0 0 0").split() == ["0", "0", "0"], "table visuals are not rotated"
        scale = np.array(visual.find("geometry/mesh").get("scale").split(), float)
        boxes.append((np.array(origin.get("xyz").split(), float), scale / 2))
    return boxes


@pytest.fixture(scope="module")
def table():
    return demo_body("table")


def test_demo_table_parts_and_known_points(table):
    boxes = _table_boxes()
    assert len(table.parts) == 5 == len(boxes), f"{len(table.parts)} parts, URDF has {len(boxes)} visuals"
    open_parts = [i for i, p in enumerate(table.parts) if not (p.is_watertight and p.is_winding_consistent)]
    assert not open_parts, f"parts {open_parts} are not watertight after clean_part"
    (top_centre, top_half), = [b for b in boxes if b[1][0] > 0.5]  # the top is 1.5 m long, legs 0.1 m
    thickness, top_surface = 2 * top_half[2], top_centre[2] + top_half[2]
    assert np.isclose(thickness, 0.05) and np.isclose(top_surface, 0.625), f"{thickness}, {top_surface}"
    x = np.array([top_centre,  # middle of the top: half its thickness inside
                  top_centre + [0, 0, 1.0],  # 1 m above the top's mid-plane
                  [0, 0, top_surface + 1.0],  # 1 m above its upper surface
                  [0, 0, 0.3],  # under the top, between the legs: distance to the underside
                  [0.65, 0.4, 0.578]])  # where a leg (up to 0.58 m) overlaps the top (from 0.575 m)
    underside = top_centre[2] - top_half[2]
    # In the overlap the deeper part wins (min over parts): 3 mm into the top beats 2 mm into the leg.
    expected = [-thickness / 2, 1.0 - thickness / 2, 1.0, underside - 0.3, -(0.578 - underside)]
    d, gradient = ExactDistance(table)(x)
    _assert_close(d, expected, VALUE_TOL, x, "table distances at known points")
    _assert_close(gradient[1:3], [[0, 0, 1], [0, 0, 1]], 1e-6, x[1:3], "table gradient above the top")


def test_demo_table_is_min_over_its_urdf_boxes(table):
    boxes = _table_boxes()
    rng = np.random.default_rng(12)
    lo, hi = table.bounds
    x = np.concatenate([rng.uniform(lo - 0.3, hi + 0.3, (20000, 3)),
                        *(_near_features(p, 2000, rng) for p in table.parts)])
    expected = np.min([_box_sdf(x - centre, half)[0] for centre, half in boxes], axis=0)
    d, _ = ExactDistance(table)(x)
    _assert_close(d, expected, VALUE_TOL, x, "table vs min over its URDF boxes")
    _assert_sign(d, expected, x, "table sign")


def test_a_fingerprint_does_not_turn_on_the_last_bits_of_a_cad_mesh():
    """A CAD part's coordinates in hundredths of a millimetre sit on 0.1 mm rounding boundaries, where the last
    bits of a loader's or the kinematics' arithmetic (which differ between kinds of CPU) would pick the side: the
    fingerprint stays the same under such bits, and still tells a part 0.1 mm larger apart."""
    part = trimesh.creation.box(extents=(0.0247, 0.0123, 0.0345))  # corners at 12.35, 6.15, 17.25 mm
    assert (np.round(part.vertices * (1 + 4e-16), 4) != np.round(part.vertices * (1 - 4e-16), 4)).any(), \
        "the premise: plain rounding to 0.1 mm turns on the last bits here"
    fingerprints = {Body("part", (trimesh.Trimesh(part.vertices * (1 + e), part.faces),)).fingerprint
                    for e in (-4e-16, 0.0, 4e-16)}
    assert len(fingerprints) == 1
    larger = trimesh.creation.box(extents=(0.0249, 0.0123, 0.0345))
    assert Body("part", (larger,)).fingerprint not in fingerprints
