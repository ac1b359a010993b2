"""Surface points and normals of a body: densely from its triangles, or as virtual depth cameras see it."""

from __future__ import annotations

import numpy as np
import trimesh

from redsdf.geometry.bodies import Body


def sample_dense(body: Body, count: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Points uniformly distributed over the body's surface by area, with the normals of their triangles.

    Surface that lies inside another part (a table leg inside the top) is dropped: it is not on the
    body's boundary, and its normals would contradict the field there.

    Args:
        body: the body to sample.
        count: number of points to draw before removing those inside other parts.
        seed: seed of the random generator.
    Returns:
        points (M, 3) float64 metres and unit outward normals (M, 3), M <= count.
    """
    rng = np.random.default_rng(seed)
    areas = np.array([p.area for p in body.parts])
    per_part = rng.multinomial(count, areas / areas.sum())
    points, normals = [], []
    for part, n in zip(body.parts, per_part):
        if n == 0:
            continue
        p, faces = trimesh.sample.sample_surface(part, int(n), seed=int(rng.integers(2**31)))
        points.append(p)
        normals.append(part.face_normals[faces])
    points, normals = np.concatenate(points), np.concatenate(normals)
    if len(body.parts) > 1:
        keep = ~_inside_other_parts(body, points)
        points, normals = points[keep], normals[keep]
    return points, normals


def surface_anchors(body: Body, count: int = 48, seed: int = 0) -> np.ndarray:
    """(count, 3) float32 points on ``body``'s surface, metres, spread by farthest-point sampling: the nearest one
    bounds the distance to the body from above (a per-link query prunes its candidates by it). Points of a part
    that lie inside another part bound it too (a path to them crosses the surface), so no inside test is made:
    trimesh's sampling alone, no ray casting."""
    points = trimesh.sample.sample_surface(body.as_mesh(), 40 * count, seed=seed)[0]
    chosen = [0]
    gap = np.linalg.norm(points - points[0], axis=1)
    for _ in range(min(count, len(points)) - 1):
        chosen.append(int(np.argmax(gap)))
        gap = np.minimum(gap, np.linalg.norm(points - points[chosen[-1]], axis=1))
    return points[chosen].astype(np.float32)


def _inside_other_parts(body: Body, points: np.ndarray, tolerance: float = 1e-6) -> np.ndarray:
    """(M,) bool: points strictly inside the union of the body (deeper than ``tolerance`` metres)."""
    from redsdf.geometry.exact import ExactDistance

    distance, _ = ExactDistance(body)(points)
    return distance < -tolerance


_CONTACT = 1e-4  # metres: a link's surface points closer than this to another link count as in contact


def sample_posed(body, q: np.ndarray, count: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Points and normals from the triangles of an articulated body in configuration q: link by link for a URDF
    body (sample_dense_posed), from its posed mesh for a SMPL one (the paper's human route)."""
    if hasattr(body, "links"):
        return sample_dense_posed(body, q, count, seed)
    return sample_dense(body.posed(q), count, seed=seed)


def sample_dense_posed(body, q: np.ndarray, count: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """``sample_dense`` for an articulated body in configuration q (dof,): points uniform by area with their
    triangles' normals, minus those inside other links: (M, 3) metres and (M, 3) unit normals, M <= count.

    Samples each link in its own frame, so nothing is rebuilt per configuration.
    """
    rng = np.random.default_rng(seed)
    poses = body.link_poses(q)[0]
    areas = np.array([link.as_mesh().area for link in body.links])
    per_link = rng.multinomial(count, areas / areas.sum())
    everything = np.arange(len(body.links))
    points, normals = [], []
    for k, (link, pose, n) in enumerate(zip(body.links, poses, per_link)):
        if n == 0:
            continue
        mesh = link.as_mesh()
        local, faces = trimesh.sample.sample_surface(mesh, int(n), seed=int(rng.integers(2**31)))
        x = local @ pose[:3, :3].T + pose[:3, 3]
        # Keep the points outside every other link, and off their surfaces: where two links touch face to face
        # the shared face is not the body's boundary, and its normal would give wrong labels one level out.
        others, _, _ = body.exact.query(x, poses, everything[everything != k], below=_CONTACT) if len(
            everything) > 1 else (np.full(len(x), np.inf), None, None)
        keep = others > _CONTACT
        points.append(x[keep])
        normals.append(mesh.face_normals[faces[keep]] @ pose[:3, :3].T)
    return np.concatenate(points), np.concatenate(normals)


# Sensor route (paper III-A): what virtual depth cameras around the object see. The authors used 14 views
# of 256 x 256 pixels with a 90 degree field of view; their normals came from Open3D (radius 0.05 m, 50
# neighbours, oriented towards the camera) on a robot about 1 m across, hence 0.05 body radii here.
_NORMAL_RADIUS_PER_RADIUS = 0.05
# Cameras stand 1.3 times as far as where the bounding sphere would just fill the view: a margin, so the
# body's silhouette stays inside the image, and pixel spacing stays proportional to the body's size.
_VIEW_MARGIN = 1.3
# Open3D statistical outlier removal, per view: its documented example values (20 neighbours, 2 sigma).
_OUTLIER_NEIGHBOURS = 20
_OUTLIER_STD_RATIO = 2.0
# Neighbours whose normals a point's normal must agree with: about two pixels around it. Ten cleaned box
# edges best of 4, 6 and 10 (99.8% of normals within 10 degrees vs 98.8% with 4), at the cost of thinning
# surfaces curved tighter than about a sixth of the body radius.
_CONSISTENCY_NEIGHBOURS = 10


def sample_sensor(body: Body, views: int = 14, resolution: int = 256, fov_deg: float = 90.0,
                  distance: float | None = None, normal_radius: float | None = None,
                  normal_neighbours: int = 50, consistency_deg: float = 10.0, depth_noise: float = 0.0,
                  voxel: float | None = None, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Points and normals of the body as virtual depth cameras around it see them (paper III-A).

    Cameras sit on a sphere around ``body.centre``, spread by a Fibonacci lattice turned by a random
    rotation drawn from ``seed``, all looking at the centre. Rays are cast against all parts at once, so
    only the outer surface of their union is hit: faces of one part inside another are never seen.
    Normals are estimated per view with Open3D and turned towards the camera that saw the point. Points
    whose normal disagrees with those of their neighbours (edges, noise) are removed, as the paper does,
    and so are Open3D's statistical outliers.

    Args:
        body: the body to look at.
        views: number of cameras.
        resolution: width and height of each depth image, pixels.
        fov_deg: field of view of each camera, degrees.
        distance: camera distance from ``body.centre``, metres; default 1.3 bounding radii divided by
            sin(fov / 2), so the whole body is in view and the pixel spacing scales with the body.
        normal_radius: search radius of the normal estimate, metres; default 0.05 bounding radii.
        normal_neighbours: at most this many neighbours in the normal estimate.
        consistency_deg: a point is removed when its normal is further than this from the normal of
            any of its ten nearest neighbours in the same view, degrees.
        depth_noise: standard deviation of Gaussian noise along each ray, metres.
        voxel: edge of a voxel grid, metres; if given, one point per voxel and normal direction is kept.
        seed: seed of the camera placement and the depth noise.
    Returns:
        points (M, 3) float64 metres in the body's base frame and unit normals (M, 3) float64 pointing
        out of the body, towards the camera that saw each point.
    """
    radius = body.radius
    # The bounding sphere's angular radius asin(r / distance) must fit in half the field of view.
    distance = _VIEW_MARGIN * radius / np.sin(np.radians(fov_deg) / 2) if distance is None else float(distance)
    normal_radius = _NORMAL_RADIUS_PER_RADIUS * radius if normal_radius is None else float(normal_radius)
    _check_sensor(views, resolution, fov_deg, distance, radius, normal_radius, normal_neighbours,
                  consistency_deg, depth_noise, voxel)
    rng = np.random.default_rng(seed)
    eyes = body.centre + distance * _view_directions(views, rng)
    scene = _raycasting_scene(body)
    points, normals = [np.empty((0, 3))], [np.empty((0, 3))]
    for eye in eyes:
        p = _depth_points(scene, eye, body.centre, fov_deg, resolution, depth_noise, rng)
        if len(p) <= _OUTLIER_NEIGHBOURS:
            continue  # a glimpse too small to estimate, or judge, a normal
        p, n = _view_normals(p, eye, normal_radius, normal_neighbours)
        keep = _consistent_normals(p, n, consistency_deg)
        points.append(p[keep])
        normals.append(n[keep])
    points, normals = np.concatenate(points), np.concatenate(normals)
    if voxel is not None:
        keep = _voxel_representatives(points, normals, float(voxel))
        points, normals = points[keep], normals[keep]
    return points, normals


def depth_camera_points(body: Body, eye, target, fov_deg: float = 60.0, resolution: int = 160,
                        depth_noise: float = 0.0, seed: int = 0) -> np.ndarray:
    """(P, 3) float64 metres, body frame: what one pinhole depth camera at ``eye`` (3,) looking at ``target``
    (3,) sees of the body (every part; the first hit per pixel), with Gaussian noise of ``depth_noise`` metres
    along each ray."""
    eye, target = np.asarray(eye, dtype=np.float64), np.asarray(target, dtype=np.float64)
    _check_sensor(1, resolution, fov_deg, float(np.linalg.norm(target - eye)), 0.0, 1.0, 3, 1.0, depth_noise, None)
    return _depth_points(_raycasting_scene(body), eye, target, fov_deg, resolution, depth_noise,
                         np.random.default_rng(seed))


def _check_sensor(views: int, resolution: int, fov_deg: float, distance: float, radius: float,
                  normal_radius: float, normal_neighbours: int, consistency_deg: float, depth_noise: float,
                  voxel: float | None) -> None:
    """Raise InputError, naming the value, for camera or filter settings that cannot work."""
    from redsdf.errors import InputError

    problems = []
    if views < 1:
        problems.append(f"views must be >= 1, got {views}")
    if resolution < 2:
        problems.append(f"resolution must be >= 2 pixels, got {resolution}")
    if not 0 < fov_deg < 180:
        problems.append(f"fov_deg must be in (0, 180), got {fov_deg}")
    if not distance > radius:
        problems.append(f"distance {distance:.4g} m puts cameras inside the body's bounding sphere "
                        f"(radius {radius:.4g} m)")
    if not normal_radius > 0 or normal_neighbours < 3:
        problems.append(f"normals need normal_radius > 0 and normal_neighbours >= 3, got "
                        f"{normal_radius} m and {normal_neighbours}")
    if not 0 < consistency_deg <= 180:
        problems.append(f"consistency_deg must be in (0, 180], got {consistency_deg}")
    if not depth_noise >= 0:
        problems.append(f"depth_noise must be >= 0 m, got {depth_noise}")
    if voxel is not None and not voxel > 0:
        problems.append(f"voxel must be > 0 m or None, got {voxel}")
    if problems:
        raise InputError("; ".join(problems))


def _view_directions(views: int, rng: np.random.Generator) -> np.ndarray:
    """(views, 3) unit vectors: a Fibonacci lattice on the sphere (even spread for any count), randomly turned."""
    i = np.arange(views) + 0.5
    z = 1 - 2 * i / views
    phi = np.pi * (3 - np.sqrt(5)) * i  # golden angle
    rho = np.sqrt(1 - z**2)
    directions = np.stack([rho * np.cos(phi), rho * np.sin(phi), z], axis=1)
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    rotation = q * np.sign(np.diag(r))  # sign fix makes the QR rotation uniformly distributed
    return directions @ rotation.T


def _raycasting_scene(body: Body):
    """An Open3D RaycastingScene holding every part: a ray stops at the first part it meets."""
    import open3d as o3d  # heavy: imported when a sensor cloud is first needed

    scene = o3d.t.geometry.RaycastingScene()
    for mesh in body.parts:
        scene.add_triangles(o3d.core.Tensor(np.asarray(mesh.vertices, np.float32)),
                            o3d.core.Tensor(np.asarray(mesh.faces, np.uint32)))
    return scene


def _depth_points(scene, eye: np.ndarray, target: np.ndarray, fov_deg: float, resolution: int,
                  depth_noise: float, rng: np.random.Generator) -> np.ndarray:
    """(P, 3) float64 metres: where the pinhole camera's rays at ``eye`` looking at ``target`` hit the body."""
    import open3d as o3d

    view = (target - eye) / np.linalg.norm(target - eye)
    # Any up vector not parallel to the view axis works; z unless the camera looks along it.
    up = np.array([0.0, 0.0, 1.0]) if abs(view[2]) < 0.9 else np.array([0.0, 1.0, 0.0])
    rays = o3d.t.geometry.RaycastingScene.create_rays_pinhole(
        fov_deg=float(fov_deg), center=target.astype(np.float32).tolist(), eye=eye.astype(np.float32).tolist(),
        up=up.tolist(), width_px=resolution, height_px=resolution)
    t_hit = scene.cast_rays(rays)["t_hit"].numpy().reshape(-1).astype(np.float64)
    rays = rays.numpy().reshape(-1, 6).astype(np.float64)
    hit = np.isfinite(t_hit)
    origin, direction = rays[hit, :3], rays[hit, 3:]
    length = t_hit[hit] * np.linalg.norm(direction, axis=1)  # Open3D's directions are not unit
    direction = direction / np.linalg.norm(direction, axis=1, keepdims=True)
    if depth_noise > 0:
        length = length + rng.normal(scale=depth_noise, size=len(length))
    return origin + length[:, None] * direction


def _view_normals(points: np.ndarray, eye: np.ndarray, radius: float, neighbours: int
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Statistical outliers of one view removed, and Open3D normals of the rest turned towards ``eye``.

    Per view, because one view sees one side of a thin part only: in a merged cloud the neighbourhood of
    a table top's upper face would reach its lower face.
    """
    import open3d as o3d

    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    cloud, _ = cloud.remove_statistical_outlier(nb_neighbors=_OUTLIER_NEIGHBOURS, std_ratio=_OUTLIER_STD_RATIO)
    cloud.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=radius, max_nn=neighbours))
    cloud.orient_normals_towards_camera_location(eye)
    normals = np.asarray(cloud.normals)
    return np.asarray(cloud.points), normals / np.linalg.norm(normals, axis=1, keepdims=True)


def _consistent_normals(points: np.ndarray, normals: np.ndarray, max_angle_deg: float) -> np.ndarray:
    """(P,) bool: the normal is within ``max_angle_deg`` of the normals of all its nearest neighbours."""
    from scipy.spatial import cKDTree

    k = min(_CONSISTENCY_NEIGHBOURS + 1, len(points))  # + 1: the point is its own nearest neighbour
    _, index = cKDTree(points).query(points, k=k, workers=-1)
    cosine = np.einsum("ij,ikj->ik", normals, normals[index])  # (P, k)
    return cosine.min(axis=1) >= np.cos(np.radians(max_angle_deg))


def _voxel_representatives(points: np.ndarray, normals: np.ndarray, voxel: float) -> np.ndarray:
    """(K,) int: indices of one point per voxel and dominant normal direction (+-x, +-y, +-z), in order.

    Open3D's voxel_down_sample averages normals, which mixes the two faces of a part thinner than the voxel;
    keeping a real point per voxel and dominant normal axis keeps both faces and their exact normals.
    """
    axis = np.argmax(np.abs(normals), axis=1)
    positive = normals[np.arange(len(normals)), axis] > 0
    keys = np.column_stack([np.floor(points / voxel).astype(np.int64), axis * 2 + positive])
    _, first = np.unique(keys, axis=0, return_index=True)
    return np.sort(first)
