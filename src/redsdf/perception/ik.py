"""The pose of a person from 3D keypoints: root pose and joint angles of the default human (or any body with the
landmarks' links) by batched Levenberg-Marquardt on the closed-form point Jacobians of its kinematics.

Per frame it minimises, over the root pose (R, t) and the joint angles q within their limits,

    sum_k  c_k rho(|| R p_k(q) + t - y_k ||)  +  w_posture || q - q_rest ||^2  +  w_smooth || x - x_previous ||^2

with y_k the observed keypoints (metres) and c_k their confidences, p_k the landmark of keypoint k in the body
frame, rho a Huber loss (a mislabelled keypoint pulls linearly, not quadratically), the posture term holding the
joints no keypoint sees, and the smoothing term (joints, root translation and rotation) tying a frame to the last
one it was warm-started from. A frame with fewer than ``min_keypoints`` confident keypoints is reported, not guessed.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from redsdf.atomic import atomic_path
from redsdf.errors import InputError
from redsdf.geometry.articulated import ArticulatedBody
from redsdf.perception.keypoints import LANDMARKS, Keypoints, landmarks_for

# Landmarks that move with the trunk alone: the first guess of the root pose aligns these.
TRUNK = ("pelvis", "left_hip", "right_hip", "left_shoulder", "right_shoulder", "spine_navel", "spine_chest", "neck",
         "left_clavicle", "right_clavicle")


@dataclass
class KeypointFitConfig:
    """How keypoints become a pose; lengths in metres, angles in radians."""

    min_keypoints: int = 6  # confident keypoints a frame needs (the root alone has 6 unknowns)
    min_confidence: float = 0.3  # a keypoint below this confidence is not used
    iterations: int = 60  # from a cold start (the first frame, or after a gap)
    warm_iterations: int = 1  # from the last frame's solution: as good as 4 when tracking at 30 Hz (README)
    tolerance: float = 1e-4  # stop when no problem's step is longer (radians and metres)
    huber: float = 0.05  # metres: residuals beyond this pull linearly
    posture_weight: float = 1e-3  # per rad^2, against the keypoints' m^2: a weak pull to the rest pose
    smoothing: float = 0.1  # per rad^2 (and per m^2 for the root's translation) towards the previous frame
    restart_after_s: float = 0.5  # a frame this long after the last solved one starts cold

    def __post_init__(self) -> None:
        if self.min_keypoints < 3 or self.iterations < 1 or self.warm_iterations < 1:
            raise ValueError("need min_keypoints >= 3 and at least one iteration")
        if min(self.huber, self.posture_weight, self.smoothing) < 0:
            raise ValueError("huber, posture_weight and smoothing must not be negative")


class BodyPoints:
    """Points fixed to a body's links, posed: world positions (B, K, 3) and their Jacobians in (t, rotation, q).

    ``links`` (K,) names the link of each point and ``offsets`` (K, 3) places it in that link's frame, metres.
    """

    def __init__(self, body: ArticulatedBody, links: list[str], offsets: np.ndarray):
        missing = [link for link in links if link not in body.chain.link_index]
        if missing:
            raise InputError(f"body '{body.name}' has no link '{missing[0]}'")
        self.body = body
        self._links = np.array([body.chain.link_index[link] for link in links])
        self._offsets = torch.as_tensor(np.asarray(offsets, dtype=np.float64).reshape(-1, 3))
        self._base = torch.from_numpy(body.base[:3, :3].astype(np.float64))

    @classmethod
    def landmarks(cls, body: ArticulatedBody, names: list[str]) -> "BodyPoints":
        """The named landmarks (``keypoints.LANDMARKS``)."""
        points = cls(body, [LANDMARKS[m][0] for m in names], np.stack([LANDMARKS[m][1] for m in names]))
        points.names = list(names)
        return points

    @classmethod
    def surface(cls, body: ArticulatedBody, per_link: int = 64, seed: int = 0) -> "BodyPoints":
        """``per_link`` points spread over each link's surface: what a pose error is measured on."""
        import trimesh

        links, offsets = [], []
        for k, (name, link) in enumerate(zip(body.link_names, body.links)):
            samples, _ = trimesh.sample.sample_surface(link.as_mesh(), per_link, seed=seed + k)
            links += [name] * len(samples)
            offsets.append(samples)
        return cls(body, links, np.concatenate(offsets))

    def body_frame(self, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Positions (B, K, 3) in the body frame and d/dq (B, K, 3, dof) for q (B, dof) radians."""
        positions, jacobians = self.body.chain.point_jacobians(q, self._links, self._offsets)
        return positions @ self._base.T, torch.einsum("ij,bkjd->bkid", self._base, jacobians)

    def at(self, q: np.ndarray, root: np.ndarray) -> np.ndarray:
        """World positions (B, K, 3) metres at q (B, J) and root poses (B, 4, 4), numpy in and out."""
        q = torch.as_tensor(np.asarray(q, dtype=np.float64)).reshape(-1, self.body.dof)
        root = torch.as_tensor(np.asarray(root, dtype=np.float64)).reshape(-1, 4, 4)
        return self.world(q, root[:, :3, :3], root[:, :3, 3], jacobian=False).numpy()

    def world(self, q: torch.Tensor, rotation: torch.Tensor, translation: torch.Tensor, jacobian: bool = True):
        """World positions (B, K, 3) for q (B, dof) and root poses (B, 3, 3), (B, 3); with ``jacobian`` also
        d/d(translation, rotation vector of a world-frame turn, q), (B, K, 3, 6 + dof)."""
        local, dq = self.body_frame(q)
        turned = torch.einsum("bij,bkj->bki", rotation, local)
        positions = turned + translation[:, None]
        if not jacobian:
            return positions
        eye = torch.eye(3, dtype=q.dtype).expand(*turned.shape[:2], 3, 3)
        return positions, torch.cat([eye, -_skew(turned), torch.einsum("bij,bkjd->bkid", rotation, dq)], dim=3)


def pose_error(body: ArticulatedBody, q: np.ndarray, root: np.ndarray, q_true: np.ndarray, root_true: np.ndarray,
               points: BodyPoints | None = None) -> np.ndarray:
    """(B,) metres: the mean distance between the body's surface points (``BodyPoints.surface``) at two poses,
    q (B, J) radians with root poses (B, 4, 4) against the true ones."""
    points = points or BodyPoints.surface(body)
    return np.linalg.norm(points.at(q, root) - points.at(q_true, root_true), axis=2).mean(axis=1)


@dataclass
class KeypointTrack:
    """Poses fitted to T frames: NaN where a frame was not solved (``reasons`` says why)."""

    timestamps: np.ndarray  # (T,) seconds
    joint_names: tuple[str, ...]
    q: np.ndarray  # (T, J) radians
    root: np.ndarray  # (T, 4, 4) world pose of the body frame
    residual: np.ndarray  # (T, K) metres, each keypoint's distance from its fitted landmark; NaN where not used
    keypoint_names: tuple[str, ...] = ()
    reasons: dict[int, str] = field(default_factory=dict)

    @property
    def solved(self) -> np.ndarray:
        return np.isfinite(self.q).all(axis=1)

    def summary(self) -> dict:
        """Fit errors (mm) overall and per keypoint over the solved frames, and the frames not solved."""
        used = self.residual[self.solved]
        per_keypoint = {n: round(float(np.nanmean(used[:, k])) * 1e3, 2) for k, n in enumerate(self.keypoint_names)
                        if np.isfinite(used[:, k]).any()}
        finite = used[np.isfinite(used)]
        return {"frames": int(len(self.timestamps)), "solved": int(self.solved.sum()),
                "mean_mm": round(float(finite.mean()) * 1e3, 2) if finite.size else None,
                "median_mm": round(float(np.median(finite)) * 1e3, 2) if finite.size else None,
                "p95_mm": round(float(np.percentile(finite, 95)) * 1e3, 2) if finite.size else None,
                "per_keypoint_mm": per_keypoint,
                "not_solved": {str(k): v for k, v in sorted(self.reasons.items())}}

    def to_clip(self, body: str = "human"):
        """A clip at the frames' median rate; a frame not solved holds the last solved pose (the clip format has a
        pose in every frame; ``reasons`` keeps which were held)."""
        from redsdf.motion.clip import Clip

        solved = np.flatnonzero(self.solved)
        if not len(solved):
            raise InputError("no frame could be solved: nothing to make a clip of")
        index = np.maximum.accumulate(np.where(self.solved, np.arange(len(self.q)), -1))
        index = np.where(index < 0, solved[0], index)
        fps = 1.0 / float(np.median(np.diff(self.timestamps))) if len(self.timestamps) > 1 else 30.0
        return Clip(fps, self.joint_names, self.q[index], self.root[index], body=body)

    def write(self, path: str | os.PathLike) -> Path:
        """An ``.npz`` of every array (no pickle), written under a temporary name."""
        path = Path(path)
        with atomic_path(path) as tmp, open(tmp, "wb") as handle:
            np.savez(handle, timestamps=self.timestamps, joint_names=np.array(self.joint_names), q=self.q,
                     root=self.root, residual=self.residual, keypoint_names=np.array(self.keypoint_names))
        return path


class KeypointFitter:
    """Fits ``body`` to keypoints named ``names`` (a tracker's, in ``format`` or any known one).

    ``fit(positions, confidence)`` solves a batch of independent frames; ``update(positions, confidence, time_s)``
    solves the next frame of a stream, warm-started and smoothed from the last; ``track(keypoints)`` runs a whole
    recording through ``update``.
    """

    def __init__(self, body: ArticulatedBody, names, format: str | None = None,
                 config: KeypointFitConfig | None = None, limits: np.ndarray | None = None):
        self.body, self.config = body, config or KeypointFitConfig()
        self.names = tuple(names)
        self.landmarks = BodyPoints.landmarks(body, landmarks_for(self.names, format))
        limits = body.limits if limits is None else np.asarray(limits, dtype=np.float64)
        self.lower, self.upper = (torch.from_numpy(limits[:, k].astype(np.float64)) for k in (0, 1))
        self.rest = torch.from_numpy(np.clip(body.default_q, limits[:, 0], limits[:, 1]).astype(np.float64))
        self._trunk = np.array([m in TRUNK for m in self.landmarks.names])
        self.reset()

    def reset(self) -> None:
        """Forget the stream: the next ``update`` starts cold."""
        self._last: tuple[torch.Tensor, torch.Tensor, torch.Tensor] | None = None
        self._last_time = -np.inf

    # --- one stream ----------------------------------------------------------------------------------------------

    def update(self, positions: np.ndarray, confidence: np.ndarray, time_s: float
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray] | str:
        """The next frame of a stream, (K, 3) metres and (K,): its q (J,), root pose (4, 4) and per-keypoint
        residual (K,) metres, or the reason (a string) it was not solved."""
        c = self.config
        y, weights = self._observations(np.asarray(positions)[None], np.asarray(confidence)[None])
        used = int((weights[0] > 0).sum())
        if used < c.min_keypoints:
            return f"{used} confident keypoints, fewer than {c.min_keypoints}"
        warm = self._last is not None and time_s - self._last_time <= c.restart_after_s
        start = self._last if warm else None
        q, rotation, translation, residual = self._solve(y, weights, start,
                                                         c.warm_iterations if warm else c.iterations)
        self._last, self._last_time = (q, rotation, translation), time_s
        return q[0].numpy().copy(), _pose(rotation[0], translation[0]), residual[0]

    def track(self, keypoints: Keypoints) -> KeypointTrack:
        """Every frame of a recording, in order."""
        self.reset()
        count, dof = keypoints.frames, self.body.dof
        q, root = np.full((count, dof), np.nan), np.full((count, 4, 4), np.nan)
        residual, reasons = np.full((count, len(self.names)), np.nan), {}
        for k in range(count):
            result = self.update(keypoints.positions[k], keypoints.confidence[k], float(keypoints.timestamps[k]))
            if isinstance(result, str):
                reasons[k] = result
            else:
                q[k], root[k], residual[k] = result
        return KeypointTrack(keypoints.timestamps, self.body.joint_names, q, root, residual, self.names, reasons)

    # --- a batch of frames ---------------------------------------------------------------------------------------

    def fit(self, positions: np.ndarray, confidence: np.ndarray | None = None
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Independent frames from cold starts: positions (B, K, 3) metres, confidence (B, K) (default 1).
        Returns q (B, J), root poses (B, 4, 4) and residuals (B, K) metres (NaN where a keypoint was not used);
        InputError if a frame has too few confident keypoints."""
        positions = np.asarray(positions, dtype=np.float64)
        confidence = np.ones(positions.shape[:2]) if confidence is None else np.asarray(confidence)
        y, weights = self._observations(positions, confidence)
        counts = (weights > 0).sum(dim=1)
        if (counts < self.config.min_keypoints).any():
            k = int(torch.argmin(counts))
            raise InputError(f"frame {k} has {int(counts[k])} confident keypoints, fewer than "
                             f"{self.config.min_keypoints}")
        q, rotation, translation, residual = self._solve(y, weights, None, self.config.iterations)
        return q.numpy(), np.stack([_pose(r, t) for r, t in zip(rotation, translation)]), residual

    # --- the solver ----------------------------------------------------------------------------------------------

    def _observations(self, positions: np.ndarray, confidence: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
        if positions.shape[1:] != (len(self.names), 3) or confidence.shape != positions.shape[:2]:
            raise InputError(f"keypoints must be (frames, {len(self.names)}, 3) with confidence (frames, "
                             f"{len(self.names)}), got {positions.shape} and {confidence.shape}")
        seen = np.isfinite(positions).all(axis=2) & (confidence >= self.config.min_confidence)
        weights = torch.from_numpy(np.where(seen, confidence, 0.0).astype(np.float64))
        return torch.from_numpy(np.where(seen[..., None], positions, 0.0).astype(np.float64)), weights

    def _initial(self, y: torch.Tensor, weights: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Rest pose, the root aligning its trunk landmarks (or every landmark seen) with the keypoints."""
        q = self.rest.expand(len(y), -1).clone()
        local, _ = self.landmarks.body_frame(q)
        trunk = torch.from_numpy(self._trunk)[None] & (weights > 0)
        use = torch.where((trunk.sum(dim=1, keepdim=True) >= 3), trunk, weights > 0).double()
        rotation, translation = _align(local, y, use)
        return q, rotation, translation

    def _solve(self, y, weights, start, iterations):
        """Levenberg-Marquardt from ``start`` (q, rotation, translation of the previous frame, which the smoothing
        then pulls towards) or, with None, from the rest pose aligned to the trunk: q (B, J), rotations
        (B, 3, 3), translations (B, 3) and the residuals (B, K) metres, NaN where a keypoint was not used."""
        c = self.config
        q, rotation, translation = self._initial(y, weights) if start is None else (t.clone() for t in start)
        previous = None if start is None else (q.clone(), rotation.clone(), translation.clone())
        count, dof = q.shape
        prior = torch.zeros(count, 6 + dof, dtype=torch.float64)
        prior[:, 6:] = c.posture_weight
        if previous is not None:
            prior += c.smoothing
        damping = torch.full((count, 1), 1e-3, dtype=torch.float64)
        state = self._evaluate(y, weights, q, rotation, translation, previous)
        for _ in range(iterations):
            _, jacobian, error, cost = state
            robust = weights * _huber_weight(error.norm(dim=2), c.huber)
            J = jacobian.reshape(count, -1, 6 + dof)
            w = robust.repeat_interleave(3, dim=1)
            H = torch.einsum("bni,bn,bnj->bij", J, w, J) + torch.diag_embed(prior)
            g = torch.einsum("bni,bn,bn->bi", J, w, error.reshape(count, -1))
            g = g + prior * self._deviation(q, rotation, translation, previous)
            scaled = damping[:, :, None] * torch.diag_embed(H.diagonal(dim1=1, dim2=2) + 1e-9)
            step = -torch.linalg.solve(H + scaled, g)
            trial = self._apply(q, rotation, translation, step)
            trial_state = self._evaluate(y, weights, *trial, previous)
            better = trial_state[3] <= cost  # Levenberg-Marquardt: keep a step that lowers the cost, else damp more
            q, rotation, translation = (torch.where(_expand(better, a), a, b) for a, b in
                                        zip(trial, (q, rotation, translation)))
            state = tuple(torch.where(_expand(better, a), a, b) for a, b in zip(trial_state, state))
            damping = torch.where(better[:, None], damping * 0.3, damping * 10).clamp(1e-7, 1e7)
            if float(step.abs().max()) < c.tolerance:
                break
        residual = torch.where(weights > 0, state[2].norm(dim=2), torch.nan).numpy()
        return q, rotation, translation, residual

    def _apply(self, q, rotation, translation, step):
        turned = _rodrigues(step[:, 3:6]) @ rotation
        return (torch.minimum(torch.maximum(q + step[:, 6:], self.lower), self.upper), turned,
                translation + step[:, :3])

    def _deviation(self, q, rotation, translation, previous) -> torch.Tensor:
        """(B, 6 + dof): how far the estimate lies from the previous frame's (root and q) and, for q, from rest,
        in the units of the prior's weights."""
        if previous is None:
            return torch.cat([torch.zeros(len(q), 6, dtype=q.dtype), q - self.rest], dim=1)
        c = self.config
        q_prev, r_prev, t_prev = previous
        total = c.smoothing + c.posture_weight
        blended = (c.smoothing * (q - q_prev) + c.posture_weight * (q - self.rest)) / total
        return torch.cat([translation - t_prev, _vee(rotation @ r_prev.transpose(1, 2)), blended], dim=1)

    def _evaluate(self, y, weights, q, rotation, translation, previous):
        """Positions (B, K, 3), their Jacobian, the errors to the keypoints (B, K, 3) and the cost (B,)."""
        c = self.config
        positions, jacobian = self.landmarks.world(q, rotation, translation)
        error = positions - y
        cost = (weights * _huber(error.norm(dim=2), c.huber)).sum(dim=1)
        cost = cost + c.posture_weight * ((q - self.rest) ** 2).sum(dim=1)
        if previous is not None:
            q_prev, r_prev, t_prev = previous
            cost = cost + c.smoothing * (((q - q_prev) ** 2).sum(dim=1) + ((translation - t_prev) ** 2).sum(dim=1)
                                         + (_vee(rotation @ r_prev.transpose(1, 2)) ** 2).sum(dim=1))
        return positions, jacobian, error, cost

    def landmark_positions(self, q: np.ndarray, root: np.ndarray) -> np.ndarray:
        """World positions (B, K, 3) of this fitter's keypoints on the body at q (B, J) and root poses (B, 4, 4):
        what a perfect tracker would report."""
        return self.landmarks.at(q, root)


def _expand(mask: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
    """A (B,) mask shaped to broadcast against ``like`` (B, ...)."""
    return mask.reshape(-1, *([1] * (like.dim() - 1)))


def _huber(distance: torch.Tensor, delta: float) -> torch.Tensor:
    """rho(r): r^2 within delta, 2 delta r - delta^2 beyond (metres^2)."""
    if delta <= 0:
        return distance ** 2
    return torch.where(distance <= delta, distance ** 2, 2 * delta * distance - delta ** 2)


def _huber_weight(distance: torch.Tensor, delta: float) -> torch.Tensor:
    """The iteratively reweighted least-squares weight of ``_huber``: 1 within delta, delta / r beyond."""
    if delta <= 0:
        return torch.ones_like(distance)
    return torch.where(distance <= delta, torch.ones_like(distance), delta / distance.clamp(min=1e-12))


def _skew(v: torch.Tensor) -> torch.Tensor:
    """[v]_x (..., 3, 3) for vectors (..., 3): [v]_x w = v x w."""
    zero = torch.zeros_like(v[..., 0])
    return torch.stack([torch.stack([zero, -v[..., 2], v[..., 1]], -1),
                        torch.stack([v[..., 2], zero, -v[..., 0]], -1),
                        torch.stack([-v[..., 1], v[..., 0], zero], -1)], -2)


def _vee(m: torch.Tensor) -> torch.Tensor:
    """The rotation vector of a small rotation (B, 3, 3), (B, 3): the axial part of (M - M^T) / 2."""
    return 0.5 * torch.stack([m[:, 2, 1] - m[:, 1, 2], m[:, 0, 2] - m[:, 2, 0], m[:, 1, 0] - m[:, 0, 1]], dim=1)


def _rodrigues(w: torch.Tensor) -> torch.Tensor:
    """Rotation matrices (B, 3, 3) of rotation vectors (B, 3) radians."""
    angle = w.norm(dim=1, keepdim=True).clamp(min=1e-12)
    k = _skew(w / angle)
    angle = angle[:, :, None]
    return torch.eye(3, dtype=w.dtype) + torch.sin(angle) * k + (1 - torch.cos(angle)) * (k @ k)


def _align(local: torch.Tensor, y: torch.Tensor, weights: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The rigid motion (B, 3, 3), (B, 3) taking points local (B, K, 3) closest to y (B, K, 3) in the weighted
    least-squares sense (Kabsch), weights (B, K)."""
    total = weights.sum(dim=1, keepdim=True).clamp(min=1e-12)
    mean_local = (weights[..., None] * local).sum(dim=1) / total
    mean_y = (weights[..., None] * y).sum(dim=1) / total
    covariance = torch.einsum("bk,bki,bkj->bij", weights, y - mean_y[:, None], local - mean_local[:, None])
    u, _, vt = torch.linalg.svd(covariance)
    sign = torch.sign(torch.linalg.det(u @ vt))
    fix = torch.diag_embed(torch.stack([torch.ones_like(sign), torch.ones_like(sign), sign], dim=1))
    rotation = u @ fix @ vt
    return rotation, mean_y - torch.einsum("bij,bj->bi", rotation, mean_local)


def _pose(rotation: torch.Tensor, translation: torch.Tensor) -> np.ndarray:
    pose = np.eye(4)
    pose[:3, :3], pose[:3, 3] = rotation.numpy(), translation.numpy()
    return pose
