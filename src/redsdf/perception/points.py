"""Points fixed to a body's links, posed (landmarks for keypoints, surface points for pose errors), and the
rotation and robust-loss helpers the keypoint fit and the cloud refinement share."""

from __future__ import annotations

import numpy as np
import torch

from redsdf.errors import InputError
from redsdf.geometry.articulated import ArticulatedBody
from redsdf.geometry.kinematics import Chain
from redsdf.perception.keypoints import LANDMARKS


class BodyPoints:
    """Points fixed to a body's links, posed: world positions (B, K, 3) and their Jacobians in (t, rotation, q).

    ``links`` (K,) names the link of each point and ``offsets`` (K, 3) places it in that link's frame, metres.
    ``chain`` is the kinematics they ride on: the body's, or a rescaled one (``rescaled``).
    """

    def __init__(self, body: ArticulatedBody, links: list[str], offsets: np.ndarray, chain: Chain | None = None):
        self.chain = chain or body.chain
        missing = [link for link in links if link not in self.chain.link_index]
        if missing:
            raise InputError(f"body '{body.name}' has no link '{missing[0]}'")
        self.body = body
        self.link_names = list(links)
        self.offsets = np.asarray(offsets, dtype=np.float64).reshape(-1, 3)
        self.names: list[str] = []
        self._links = np.array([self.chain.link_index[link] for link in links])
        self._offsets = torch.as_tensor(self.offsets)
        self._base = torch.from_numpy(body.base[:3, :3].astype(np.float64))

    @classmethod
    def landmarks(cls, body: ArticulatedBody, names: list[str]) -> "BodyPoints":
        """The named landmarks (``keypoints.LANDMARKS``, placed on the default human and moved with the body's
        scale: ``ArticulatedBody.placed``)."""
        links = [LANDMARKS[m][0] for m in names]
        points = cls(body, links, body.placed(links, np.stack([LANDMARKS[m][1] for m in names])))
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

    def rescaled(self, ratios: dict[str, float]) -> "BodyPoints":
        """The same points on the body with each link scaled about its own frame by ``ratios[link]`` (1 where not
        named): the chain's offsets (``Chain.scaled``) and the points' own. A ratio of 0 collapses a link: the
        points then move only with the links that keep theirs (``size.BodySize.basis``)."""
        factor = np.array([ratios.get(link, 1.0) for link in self.link_names])
        points = BodyPoints(self.body, self.link_names, self.offsets * factor[:, None], self.chain.scaled(ratios))
        points.names = self.names
        return points

    def local(self, q: torch.Tensor) -> torch.Tensor:
        """Positions (B, K, 3) in the body frame for q (B, dof) radians, without Jacobians."""
        poses = self.chain.forward(q)[:, self._links]
        positions = (poses[..., :3, :3] @ self._offsets.unsqueeze(-1)).squeeze(-1) + poses[..., :3, 3]
        return positions @ self._base.T

    def body_frame(self, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Positions (B, K, 3) in the body frame and d/dq (B, K, 3, dof) for q (B, dof) radians."""
        positions, jacobians = self.chain.point_jacobians(q, self._links, self._offsets)
        return positions @ self._base.T, torch.einsum("ij,bkjd->bkid", self._base, jacobians)

    def at(self, q: np.ndarray, root: np.ndarray) -> np.ndarray:
        """World positions (B, K, 3) metres at q (B, J) and root poses (B, 4, 4), numpy in and out."""
        q = torch.as_tensor(np.asarray(q, dtype=np.float64)).reshape(-1, self.chain.dof)
        root = torch.as_tensor(np.asarray(root, dtype=np.float64)).reshape(-1, 4, 4)
        return self.world(q, root[:, :3, :3], root[:, :3, 3], jacobian=False).numpy()

    def world(self, q: torch.Tensor, rotation: torch.Tensor, translation: torch.Tensor, jacobian: bool = True):
        """World positions (B, K, 3) for q (B, dof) and root poses (B, 3, 3), (B, 3); with ``jacobian`` also
        d/d(translation, rotation vector of a world-frame turn, q), (B, K, 3, 6 + dof)."""
        if not jacobian:
            return torch.einsum("bij,bkj->bki", rotation, self.local(q)) + translation[:, None]
        local, dq = self.body_frame(q)
        turned = torch.einsum("bij,bkj->bki", rotation, local)
        positions = turned + translation[:, None]
        eye = torch.eye(3, dtype=q.dtype).expand(*turned.shape[:2], 3, 3)
        return positions, torch.cat([eye, -_skew(turned), torch.einsum("bij,bkjd->bkid", rotation, dq)], dim=3)


def pose_error(body: ArticulatedBody, q: np.ndarray, root: np.ndarray, q_true: np.ndarray, root_true: np.ndarray,
               points: BodyPoints | None = None) -> np.ndarray:
    """(B,) metres: the mean distance between the body's surface points (``BodyPoints.surface``) at two poses,
    q (B, J) radians with root poses (B, 4, 4) against the true ones."""
    points = points or BodyPoints.surface(body)
    return np.linalg.norm(points.at(q, root) - points.at(q_true, root_true), axis=2).mean(axis=1)


def apply_step(q: torch.Tensor, rotation: torch.Tensor, translation: torch.Tensor, step: torch.Tensor,
               lower: torch.Tensor, upper: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """A Levenberg-Marquardt step (B, 6 + dof) (translation, world-frame rotation vector, q) applied to q (B, dof)
    kept within [lower, upper], rotations (B, 3, 3) and translations (B, 3)."""
    turned = _rodrigues(step[:, 3:6]) @ rotation
    return torch.minimum(torch.maximum(q + step[:, 6:], lower), upper), turned, translation + step[:, :3]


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
