"""Refining a person's pose on a depth point cloud with the learned human field as the energy.

Points a depth camera sees of the person lie on the body's surface, so at the right root pose (R, t) and joint
angles q the field reads zero at each: the refinement minimises, by Levenberg-Marquardt,

    (1 / N) sum_i w_i rho( d(R^T (x_i - t), q) )  +  w_start || (t, rotation, q) - start ||^2

with rho the Geman-McClure loss (scale ``robust_scale``), so a point far from the 0-level (the table, the floor, a
second person) pulls less the farther it lies, and points farther than ``inlier_distance`` not at all. The field's
gradient in x and its closed-form gradient in q (``LinkField.distance_with_q_gradient``) give each residual's
Jacobian; the start term keeps what the cloud does not see (the far side, the hidden arm) where the keypoints put it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from redsdf.errors import InputError
from redsdf.perception.points import _pose, _rodrigues, _vee


@dataclass
class CloudFitConfig:
    """How a cloud refines a pose; lengths in metres, angles in radians."""

    iterations: int = 15
    robust_scale: float = 0.01  # Geman-McClure's sigma at the end: residuals beyond it count less and less
    start_scale: float = 0.03  # sigma at the start, halved every ``anneal_every`` iterations down to robust_scale
    # (graduated non-convexity: a start off by centimetres is pulled in before the loss turns narrow)
    anneal_every: int = 3
    inlier_distance: float = 0.05  # points farther than this from the 0-level are not the person's
    start_weight: float = 1e-6  # per rad^2 (m^2 for the root), against the mean squared residual: the start's pull
    # (10 frames of benchmarks/bench_perception.py: 1e-3 left 19 mm of pose error, 1e-6 3 mm)
    max_points: int = 3000  # a cloud larger than this is subsampled (evenly, seeded)
    seed: int = 0

    def __post_init__(self) -> None:
        if self.iterations < 1 or self.anneal_every < 1 or self.start_scale < self.robust_scale or self.robust_scale <= 0 or self.inlier_distance <= 0 or self.start_weight < 0:
            raise ValueError("need iterations >= 1, robust_scale > 0, inlier_distance > 0 and start_weight >= 0")


@dataclass
class CloudFit:
    """The refined pose and what the cloud said about it."""

    q: np.ndarray  # (J,) radians
    root: np.ndarray  # (4, 4) world pose of the body frame
    inliers: int  # points within inlier_distance of the 0-level at the end
    mean_abs_distance: float  # metres, over the inliers at the end
    start_mean_abs_distance: float  # metres, the same at the start
    iterations: int


def refine_on_cloud(field, points: np.ndarray, q: np.ndarray, root: np.ndarray,
                    config: CloudFitConfig | None = None) -> CloudFit:
    """Refine the pose (q (J,) radians, root (4, 4)) of the body ``field`` models on ``points`` (N, 3) metres,
    world frame, that a depth camera saw of it (with whatever else it saw).

    ``field`` needs ``distance_with_q_gradient`` (the per-link models, ``LinkField``); q is kept within its
    joint limits.
    """
    c = config or CloudFitConfig()
    if not hasattr(field, "distance_with_q_gradient"):
        raise InputError("refining on a cloud needs a field with a closed-form q-gradient (a per-link model, "
                         "e.g. 'human-motion-links')")
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3 or not np.isfinite(points).all() or len(points) < 10:
        raise InputError(f"a cloud must be (N >= 10, 3) finite points, got shape {points.shape}")
    limits = field.joint_limits if field.joint_limits is not None else np.full((field.dof, 2), [-np.inf, np.inf])
    q = np.clip(q, limits[:, 0], limits[:, 1])
    points = _near_start(field, points, q, root, 2 * c.inlier_distance)
    if len(points) > c.max_points:
        points = points[np.random.default_rng(c.seed).choice(len(points), c.max_points, replace=False)]
    lower, upper = (torch.from_numpy(np.asarray(limits[:, k], dtype=np.float64)) for k in (0, 1))
    x = torch.from_numpy(points)
    start = (torch.from_numpy(q.astype(np.float64)),
             torch.from_numpy(np.asarray(root[:3, :3], dtype=np.float64)),
             torch.from_numpy(np.asarray(root[:3, 3], dtype=np.float64)))
    state = start
    sigma = c.start_scale
    evaluation = _evaluate(field, x, *state)
    first = evaluation
    damping, done = 1e-3, 0
    for done in range(1, c.iterations + 1):
        sigma = max(c.robust_scale, c.start_scale * 0.5 ** ((done - 1) // c.anneal_every))
        jacobian, distance = evaluation
        weights = _weights(distance, sigma, c.inlier_distance)
        cost = _cost(distance, state, start, sigma, c)
        H = torch.einsum("ni,n,nj->ij", jacobian, weights, jacobian) / len(x)
        g = torch.einsum("ni,n,n->i", jacobian, weights, distance) / len(x)
        H = H + c.start_weight * torch.eye(len(H), dtype=H.dtype)
        g = g + c.start_weight * _deviation(state, start)
        step = -torch.linalg.solve(H + damping * torch.diag(H.diagonal() + 1e-12), g)
        trial = (torch.minimum(torch.maximum(state[0] + step[6:], lower), upper),
                 _rodrigues(step[None, 3:6])[0] @ state[1], state[2] + step[:3])
        trial_evaluation = _evaluate(field, x, *trial)
        if _cost(trial_evaluation[1], trial, start, sigma, c) <= cost:
            state, evaluation, damping = trial, trial_evaluation, max(damping * 0.3, 1e-7)
        else:
            damping = min(damping * 10, 1e7)
    distance, start_distance = evaluation[1], first[1]
    inliers, start_inliers = distance.abs() <= c.inlier_distance, start_distance.abs() <= c.inlier_distance
    return CloudFit(state[0].numpy(), _pose(state[1], state[2]), int(inliers.sum()),
                    float(distance[inliers].abs().mean()) if inliers.any() else float("nan"),
                    float(start_distance[start_inliers].abs().mean()) if start_inliers.any() else float("nan"), done)


def _near_start(field, points: np.ndarray, q: np.ndarray, root: np.ndarray, reach: float) -> np.ndarray:
    """The points (M, 3) within ``reach`` metres of the body at the start: the rest is the table, the floor or
    the room, and would only dilute the subsample."""
    local = (points - root[:3, 3]) @ root[:3, :3]
    distance = np.asarray(field.distance_only(local.astype(np.float32), q.astype(np.float32)))
    near = points[np.abs(distance) <= reach]
    if len(near) < 10:
        raise InputError(f"only {len(near)} of the cloud's {len(points)} points lie within {reach:.2f} m of the "
                         "starting pose: is the cloud in the same frame as the pose?")
    return near


def _evaluate(field, x: torch.Tensor, q: torch.Tensor, rotation: torch.Tensor, translation: torch.Tensor
              ) -> tuple[torch.Tensor, torch.Tensor]:
    """Per point: the Jacobian (N, 6 + J) of its distance in (t, a world-frame turn, q) and the distance (N,)."""
    offset = x - translation
    local = offset @ rotation  # R^T (x - t), row-wise
    distance, gradient, q_gradient = field.distance_with_q_gradient(local.float(), q.float())
    world_gradient = gradient.double() @ rotation.T
    # x_local = R^T exp(-[w]) (x - t - dt): d falls along the world gradient as t moves, and turns with w x offset
    jacobian = torch.cat([-world_gradient, torch.cross(world_gradient, offset, dim=1), q_gradient.double()], dim=1)
    return jacobian, distance.double()


def _weights(distance: torch.Tensor, sigma: float, gate: float) -> torch.Tensor:
    """Geman-McClure's reweighting sigma^4 / (d^2 + sigma^2)^2 (N,), zero beyond the gate."""
    weights = sigma ** 4 / (distance ** 2 + sigma ** 2) ** 2
    return torch.where(distance.abs() <= gate, weights, torch.zeros_like(weights))


def _cost(distance: torch.Tensor, state, start, sigma: float, c: CloudFitConfig) -> float:
    """The energy (m^2): the mean robust residual, every point beyond the gate at the gate's value, plus the
    start term."""
    clipped = distance.abs().clamp(max=c.inlier_distance)
    robust = sigma ** 2 * clipped ** 2 / (clipped ** 2 + sigma ** 2)
    return float(robust.mean()) + c.start_weight * float((_deviation(state, start) ** 2).sum())


def _deviation(state, start) -> torch.Tensor:
    """(6 + J,): the pose's offset from the start (translation, rotation vector, q)."""
    q, rotation, translation = state
    q0, r0, t0 = start
    return torch.cat([translation - t0, _vee((rotation @ r0.T)[None])[0], q - q0])


def synthetic_cloud(body, q: np.ndarray, root: np.ndarray, distance: float = 1.6, resolution: int = 100,
                    depth_noise: float = 0.003, clutter: bool = True, seed: int = 0) -> np.ndarray:
    """(N, 3) metres, world frame: what one depth camera ``distance`` metres in front of a person at (q (J,),
    root (4, 4)) sees, 20 cm above the pelvis, looking at it (70 degrees, ``resolution`` pixels square, Gaussian
    noise along each ray); with ``clutter`` also the floor and a box beside the person, the outliers a real cloud
    holds. For checking a refinement against a known pose."""
    import trimesh

    from redsdf.geometry.bodies import Body
    from redsdf.data.surface import depth_camera_points

    root = np.asarray(root, dtype=np.float64)
    parts = [m.copy().apply_transform(root) for m in body.posed(q).parts]
    if clutter:
        floor = trimesh.creation.box(extents=(4.0, 4.0, 0.02))
        floor.apply_translation((root[0, 3], root[1, 3], -0.01))
        box = trimesh.creation.box(extents=(0.4, 0.4, 0.7))
        box.apply_translation(root[:3, 3] + root[:3, :3] @ np.array([0.2, 0.55, -0.7]))
        parts += [floor, box]
    eye = root[:3, 3] + root[:3, :3] @ np.array([distance, 0.0, 0.2])
    return depth_camera_points(Body("scene", tuple(parts)), eye, root[:3, 3], fov_deg=70, resolution=resolution,
                               depth_noise=depth_noise, seed=seed)
