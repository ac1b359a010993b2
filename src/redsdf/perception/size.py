"""A person's size from keypoints: the default human scaled by one factor, or segment by segment, fitted jointly
with the poses of a few frames.

A size is S ratios theta, one per *segment* (a set of the body's rigid-group frames: both thighs, say); every link
is then scaled about its own frame by its segment's ratio, and each joint's offset by its parent's
(``geometry.articulated.link_ratios``, as ``ArticulatedBody.scaled`` and ``LinkField.scaled`` build the body and
its field). A landmark's position in the body frame is linear in theta at fixed q: it is a sum of joint offsets
and its own offset, each turned by q and scaled by one link's ratio, so

    p_k(q, theta) = sum_s theta_s p_k(q, e_s)

with e_s the size in which segment s keeps its length and every other collapses to 0. Those S "basis" positions
are the Jacobian in theta; the fit below is Levenberg-Marquardt over the ratios and every frame's root pose and
joint angles at once, with a weak pull of each ratio towards a prior (a segment no keypoint spans, such as a
hand seen only at its wrist, keeps the prior's ratio).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from redsdf.errors import InputError
from redsdf.geometry.articulated import ArticulatedBody, link_ratios
from redsdf.perception.points import BodyPoints, _huber, _huber_weight, apply_step

# The default human's segments for a per-segment size: left and right alike (people are nearly symmetric, and
# tying the sides halves the unknowns); the trunk's three links together, since shoulders and hips alone cannot
# tell the abdomen's length from the thorax's.
HUMAN_SEGMENTS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("trunk", ("middle_pelvis", "middle_abdomen", "middle_thorax")),
    ("head", ("middle_head",)),
    ("upperarm", ("left_upperarm", "right_upperarm")),
    ("lowerarm", ("left_lowerarm", "right_lowerarm")),
    ("hand", ("left_hand", "right_hand")),
    ("upperleg", ("left_upperleg", "right_upperleg")),
    ("lowerleg", ("left_lowerleg", "right_lowerleg")),
    ("foot", ("left_foot", "right_foot")),
)


class BodySize:
    """How a body's size is told by S ratios: ``segments`` (name, group frames) partition the body's rigid-group
    frames; None makes one segment of them all (one factor for the whole body)."""

    def __init__(self, body: ArticulatedBody, segments: tuple[tuple[str, tuple[str, ...]], ...] | None = None):
        self.chain = body.chain
        self.frames = sorted({body.chain.rigid_frame(n) for n in body.link_names}, key=body.chain.link_index.get)
        segments = segments if segments is not None else (("body", tuple(self.frames)),)
        self.names = tuple(name for name, _ in segments)
        self.segment_of = {frame: k for k, (_, frames) in enumerate(segments) for frame in frames}
        unknown = [f for f in self.segment_of if f not in self.frames]
        left_out = [f for f in self.frames if f not in self.segment_of]
        if unknown or left_out:
            raise InputError(f"segments must share out the body's group frames ({', '.join(self.frames)}): "
                             f"{'unknown ' + ', '.join(unknown) if unknown else 'none for ' + ', '.join(left_out)}")

    @property
    def count(self) -> int:
        return len(self.names)

    def segments(self, theta: np.ndarray) -> dict[str, float]:
        """Group frame -> ratio for ratios theta (S,): what ``ArticulatedBody.scaled(1, ...)`` and
        ``LinkField.scaled(1, ...)`` take."""
        return {frame: float(theta[k]) for frame, k in self.segment_of.items()}

    def link_ratios(self, theta: np.ndarray) -> dict[str, float]:
        """Every chain link's ratio for segment ratios theta (S,)."""
        return link_ratios(self.chain, self.frames, 1.0, self.segments(theta))

    def basis(self, points: BodyPoints) -> list[BodyPoints]:
        """``points`` in each size e_s (segment s at its length, the others collapsed): S point sets whose
        positions, weighted by theta, sum to the points' positions at theta."""
        return [points.rescaled(self.link_ratios(np.eye(self.count)[s])) for s in range(self.count)]


@dataclass(frozen=True)
class SizeFitConfig:
    """The joint fit of a size and a few frames' poses; lengths in metres."""

    iterations: int = 40
    tolerance: float = 1e-6  # stop when no step is longer (ratios, radians, metres)
    huber: float = 0.05  # metres, as the pose fit's
    posture_weight: float = 1e-3  # per rad^2, as the pose fit's
    prior_weight: float = 1e-2  # per ratio^2 towards the prior: against 17 keypoints' m^2, a ratio no keypoint
    # spans stays at the prior, one they span moves freely (1 % of a 0.4 m bone costs 1.6e-5 m^2 per keypoint)


def fit_size(points: BodyPoints, size: BodySize, y: torch.Tensor, weights: torch.Tensor,
             start: tuple[torch.Tensor, torch.Tensor, torch.Tensor], prior: np.ndarray, rest: torch.Tensor,
             lower: torch.Tensor, upper: torch.Tensor, config: SizeFitConfig | None = None):
    """The size and poses that best explain keypoints y (N, K, 3) metres with weights (N, K) (0: not seen) of N
    frames, from poses ``start`` (q (N, dof), rotations (N, 3, 3), translations (N, 3)) and ratios ``prior``
    (S,), which the fit is also weakly pulled towards. ``points`` are the keypoints' landmarks on the body at
    ratio 1. Returns theta (S,) and the frames' q, rotations, translations and residuals (N, K) metres (NaN where
    not seen)."""
    c = config or SizeFitConfig()
    basis = size.basis(points)
    prior_t = torch.as_tensor(np.asarray(prior, dtype=np.float64))
    theta = prior_t.clone()
    q, rotation, translation = (t.clone() for t in start)
    frames, dof, count = len(q), q.shape[1], size.count
    width = 6 + dof

    def evaluate(theta, q, rotation, translation):
        posed = points.rescaled(size.link_ratios(theta.numpy()))
        positions, jacobian = posed.world(q, rotation, translation)  # (N, K, 3), (N, K, 3, 6 + dof)
        local = torch.stack([b.local(q) for b in basis], dim=-1)  # (N, K, 3, S)
        by_theta = torch.einsum("nij,nkjs->nkis", rotation, local)
        error = positions - y
        cost = (weights * _huber(error.norm(dim=2), c.huber)).sum() + c.posture_weight * ((q - rest) ** 2).sum() \
            + c.prior_weight * ((theta - prior_t) ** 2).sum()
        return jacobian, by_theta, error, cost

    state = evaluate(theta, q, rotation, translation)
    damping = 1e-3
    posture = torch.zeros(width, dtype=torch.float64)
    posture[6:] = c.posture_weight
    for _ in range(c.iterations):
        jacobian, by_theta, error, cost = state
        w = (weights * _huber_weight(error.norm(dim=2), c.huber)).repeat_interleave(3, dim=1)  # (N, 3K)
        J, T, e = jacobian.reshape(frames, -1, width), by_theta.reshape(frames, -1, count), error.reshape(frames, -1)
        H = torch.zeros(count + frames * width, count + frames * width, dtype=torch.float64)
        H[:count, :count] = torch.einsum("nri,nr,nrj->ij", T, w, T) + c.prior_weight * torch.eye(count)
        cross = torch.einsum("nri,nr,nrj->inj", T, w, J).reshape(count, -1)  # (S, N (6 + dof))
        H[:count, count:], H[count:, :count] = cross, cross.T
        H[count:, count:] = torch.block_diag(*(torch.einsum("nri,nr,nrj->nij", J, w, J) + torch.diag(posture)))
        deviation = torch.cat([torch.zeros(frames, 6, dtype=torch.float64), q - rest], dim=1)
        g = torch.cat([torch.einsum("nri,nr,nr->i", T, w, e) + c.prior_weight * (theta - prior_t),
                       (torch.einsum("nri,nr,nr->ni", J, w, e) + posture * deviation).reshape(-1)])
        step = -torch.linalg.solve(H + damping * torch.diag(H.diagonal() + 1e-9), g)
        trial = (theta + step[:count], *apply_step(q, rotation, translation, step[count:].reshape(frames, width),
                                                   lower, upper))
        trial_state = evaluate(*trial)
        if trial_state[3] <= cost:  # keep a step that lowers the cost, else damp more
            (theta, q, rotation, translation), state, damping = trial, trial_state, max(damping * 0.3, 1e-7)
        else:
            damping = min(damping * 10, 1e7)
        if float(step.abs().max()) < c.tolerance:
            break
    residual = torch.where(weights > 0, state[2].norm(dim=2), torch.nan).numpy()
    return theta.numpy(), q, rotation, translation, residual
