"""The pose of a person from 3D keypoints: root pose and joint angles of the default human (or any body with the
landmarks' links) by batched Levenberg-Marquardt on the closed-form point Jacobians of its kinematics, and the
person's size (``size``) from the first frames.

Per frame it minimises, over the root pose (R, t) and the joint angles q within their limits,

    sum_k  c_k rho(|| R p_k(q) + t - y_k ||)  +  w_posture || q - q_rest ||^2  +  w_smooth sum_i rho_s(|x_i - x_i'|)

with y_k the observed keypoints (metres) and c_k their confidences, p_k the landmark of keypoint k in the body
frame, rho a Huber loss (a mislabelled keypoint pulls linearly, not quadratically), the posture term holding the
joints no keypoint sees, and the smoothing term tying each coordinate x_i of a frame (joints, root translation and
rotation) to the last frame's x_i', which it was warm-started from: quadratic within ``smoothing_huber`` (a
tracker's jitter), linear beyond (a fast motion is not held back). A frame with fewer than ``min_keypoints``
confident keypoints is reported, not guessed.

A tracked frame is iterated until it converges (its step or its cost's fall below a tolerance) within a time
budget, or, with ``converge`` off, a fixed number of times (one, the fitter's first default, lags a hand moving
at several metres a second: docs/body-size.md). People are taller or shorter than the default human: the fit
estimates one factor for the whole body (or one per segment) from the first frames, jointly with their poses
(``size.fit_size``), and poses that body from then on.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from redsdf.atomic import atomic_path
from redsdf.errors import InputError
from redsdf.geometry.articulated import ArticulatedBody
from redsdf.perception.keypoints import Keypoints, landmarks_for
from redsdf.perception.points import (BodyPoints, _align, _expand, _huber, _huber_weight, _pose, _rodrigues,  # noqa: F401
                                      _skew, _vee, apply_step, pose_error)
from redsdf.perception.size import HUMAN_SEGMENTS, BodySize, SizeFitConfig, fit_size

# Landmarks that move with the trunk alone: the first guess of the root pose aligns these.
TRUNK = ("pelvis", "left_hip", "right_hip", "left_shoulder", "right_shoulder", "spine_navel", "spine_chest", "neck",
         "left_clavicle", "right_clavicle")
SIZES = ("fixed", "scale", "segments")


@dataclass
class KeypointFitConfig:
    """How keypoints become a pose; lengths in metres, angles in radians, times in seconds."""

    min_keypoints: int = 6  # confident keypoints a frame needs (the root alone has 6 unknowns)
    min_confidence: float = 0.3  # a keypoint below this confidence is not used
    iterations: int = 60  # from a cold start (the first frame, or after a gap)
    converge: bool = True  # a tracked frame iterates until its step is shorter than ``tolerance`` or its cost
    # falls by less than ``cost_tolerance`` of itself, within ``frame_budget_s`` and ``max_warm_iterations``;
    # False: exactly ``warm_iterations`` (the fitter's first behaviour, one iteration: it lags fast motion)
    warm_iterations: int = 1  # with converge False: iterations of every tracked frame
    max_warm_iterations: int = 20  # with converge: at most this many
    frame_budget_s: float | None = 0.025  # with converge: no new iteration starts after this long on a frame (a
    # tracker at 30 Hz leaves 33 ms; an iteration of the 36-joint human takes 1 to 2 ms on one core here); None:
    # no time limit, only ``max_warm_iterations`` (simulations, whose outcome must not depend on the machine's load)
    tolerance: float = 1e-4  # stop when no problem's step is longer (radians and metres)
    cost_tolerance: float = 1e-3  # with converge: stop when an accepted step lowers the cost by less than this
    # share of it
    huber: float = 0.05  # metres: residuals beyond this pull linearly
    posture_weight: float = 1e-3  # per rad^2, against the keypoints' m^2: a weak pull to the rest pose
    smoothing: float = 0.3  # per rad^2 (and per m^2 for the root's translation) towards the previous frame...
    smoothing_huber: float = 0.01  # ...up to this many radians (metres), linearly beyond: a tracker's jitter is
    # held back, a hand moving at 5 m/s is not (its joints turn 0.2 rad a frame at 30 Hz). The fitter's first
    # smoothing (0.1, quadratic throughout) held such a hand 2 to 8 cm behind even when converged
    restart_after_s: float = 0.5  # a frame this long after the last solved one starts cold
    size: str = "scale"  # "fixed": the body as given; "scale": one factor for the whole body, estimated from the
    # first ``size_frames`` frames; "segments": one per segment (``segments``), around that factor
    size_frames: int = 10  # frames the size is estimated from: once from the first frame, again once this many
    # have been solved, then kept until ``reset``
    segments: tuple[tuple[str, tuple[str, ...]], ...] = HUMAN_SEGMENTS  # with size "segments": (name, group frames)
    segment_prior: float = 1e-2  # per ratio^2: the pull of each segment's ratio towards the whole body's factor

    def __post_init__(self) -> None:
        if self.min_keypoints < 3 or self.iterations < 1 or self.warm_iterations < 1 or self.max_warm_iterations < 1:
            raise ValueError("need min_keypoints >= 3 and at least one iteration")
        if min(self.huber, self.posture_weight, self.smoothing, self.segment_prior) < 0:
            raise ValueError("huber, posture_weight, smoothing and segment_prior must not be negative")
        if self.size not in SIZES:
            raise ValueError(f"size must be one of {', '.join(SIZES)}, got '{self.size}'")
        if self.size_frames < 1 or (self.frame_budget_s is not None and self.frame_budget_s <= 0):
            raise ValueError(f"need size_frames >= 1 and frame_budget_s > 0, got {self.size_frames} and "
                             f"{self.frame_budget_s}")

    @classmethod
    def original(cls, **overrides) -> "KeypointFitConfig":
        """The fitter as first shipped: one iteration a tracked frame, quadratic smoothing of 0.1 towards the last
        frame, and the body's size as given."""
        return cls(**{"converge": False, "smoothing": 0.1, "smoothing_huber": 0.0, "size": "fixed", **overrides})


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
    recording through ``update``. Unless ``config.size`` is "fixed", the first frames seen (a stream's or a
    batch's) also give the person's size (``size``), which then holds until ``reset``.
    """

    def __init__(self, body: ArticulatedBody, names, format: str | None = None,
                 config: KeypointFitConfig | None = None, limits: np.ndarray | None = None):
        self.body, self.config = body, config or KeypointFitConfig()
        self.names = tuple(names)
        self._unit = BodyPoints.landmarks(body, landmarks_for(self.names, format))  # the body as given
        limits = body.limits if limits is None else np.asarray(limits, dtype=np.float64)
        self.lower, self.upper = (torch.from_numpy(limits[:, k].astype(np.float64)) for k in (0, 1))
        self.rest = torch.from_numpy(np.clip(body.default_q, limits[:, 0], limits[:, 1]).astype(np.float64))
        self._trunk = np.array([m in TRUNK for m in self._unit.names])
        self._sizes = [] if self.config.size == "fixed" else [BodySize(body)]
        if self.config.size == "segments":
            self._sizes.append(BodySize(body, self.config.segments))
        self.reset()

    def reset(self) -> None:
        """Forget the stream (the next ``update`` starts cold) and the person's size."""
        self._last: tuple[torch.Tensor, torch.Tensor, torch.Tensor] | None = None
        self._last_time = -np.inf
        self._motion: torch.Tensor | None = None  # (1, 6 + dof) how far the last tracked frame moved
        self.landmarks = self._unit
        self._scale, self._segments = 1.0, {}
        self._sizing: list[tuple[torch.Tensor, torch.Tensor, tuple]] = []  # frames the size is estimated from
        self._sized = not self._sizes  # True once the size is kept

    @property
    def size(self) -> tuple[float, dict[str, float]]:
        """The person's size relative to the body given: one factor and, with size "segments", each group frame's
        ratio on top of it; ``body.scaled(*size)`` and ``field.scaled(*size)`` are the person and their field.
        (1, {}) with size "fixed" or before the first frame."""
        return self._scale, dict(self._segments)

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
        if warm:
            solution = self._solve(y, weights, self._last, self._last, c.max_warm_iterations if c.converge
                                   else c.warm_iterations, converge=c.converge, motion=self._motion)
        else:
            solution = self._solve(y, weights, None, None, c.iterations)
        if not self._sized:
            self._sizing.append((y, weights, solution[:3]))
            if len(self._sizing) in (1, c.size_frames):  # a first guess from one frame, then from all
                ys, ws, starts = zip(*self._sizing)
                solved = self._estimate_size(torch.cat(ys), torch.cat(ws), [torch.cat(p) for p in zip(*starts)])
                solution = (*(t[-1:] for t in solved[:3]), solved[3][-1:])
                self._sized = len(self._sizing) == c.size_frames
        q, rotation, translation, residual = solution
        self._motion = self._deviation(q, rotation, translation, self._last).abs() if warm else None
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
        InputError if a frame has too few confident keypoints. Without a size yet (and size not "fixed"), the
        first ``size_frames`` frames give it first."""
        c = self.config
        positions = np.asarray(positions, dtype=np.float64)
        confidence = np.ones(positions.shape[:2]) if confidence is None else np.asarray(confidence)
        y, weights = self._observations(positions, confidence)
        counts = (weights > 0).sum(dim=1)
        if (counts < c.min_keypoints).any():
            k = int(torch.argmin(counts))
            raise InputError(f"frame {k} has {int(counts[k])} confident keypoints, fewer than {c.min_keypoints}")
        q, rotation, translation, residual = self._solve(y, weights, None, None, c.iterations)
        if not self._sized:
            first = slice(0, c.size_frames)
            self._estimate_size(y[first], weights[first], [q[first], rotation[first], translation[first]])
            self._sized = True
            q, rotation, translation, residual = self._solve(y, weights, (q, rotation, translation), None,
                                                             c.iterations)
        return q.numpy(), np.stack([_pose(r, t) for r, t in zip(rotation, translation)]), residual

    # --- the size ------------------------------------------------------------------------------------------------

    def _estimate_size(self, y: torch.Tensor, weights: torch.Tensor, start: list[torch.Tensor]):
        """The person's size from frames y (N, K, 3), weights (N, K), their poses ``start`` (q, rotations,
        translations) at the present size, jointly with the poses: one factor, then (size "segments") one ratio
        per segment pulled towards it. Poses ``landmarks`` at it; returns the frames' q, rotations, translations
        and residuals."""
        c = self.config
        whole, *parts = self._sizes
        # The whole body's factor is free (a prior of 1e-8 per ratio^2 only keeps the problem regular); each
        # segment is pulled towards it
        fit = SizeFitConfig(huber=c.huber, posture_weight=1e-5, prior_weight=1e-8)
        theta, *solved = fit_size(self._unit, whole, y, weights, tuple(start), np.array([self._scale]), self.rest,
                                  self.lower, self.upper, fit)
        self._scale, self._segments = float(theta[0]), {}
        points = self._unit.rescaled(whole.link_ratios(theta))
        if parts:
            fit = SizeFitConfig(huber=c.huber, posture_weight=c.posture_weight, prior_weight=c.segment_prior)
            ratios, *solved = fit_size(points, parts[0], y, weights, tuple(solved[:3]), np.ones(parts[0].count),
                                       self.rest, self.lower, self.upper, fit)
            self._segments = parts[0].segments(ratios)
            points = points.rescaled(parts[0].link_ratios(ratios))
        self.landmarks = points
        return solved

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
        local = self.landmarks.local(q)
        trunk = torch.from_numpy(self._trunk)[None] & (weights > 0)
        use = torch.where((trunk.sum(dim=1, keepdim=True) >= 3), trunk, weights > 0).double()
        rotation, translation = _align(local, y, use)
        return q, rotation, translation

    def _solve(self, y, weights, start, previous, iterations: int, converge: bool = False, motion=None):
        """Levenberg-Marquardt from ``start`` (q, rotation, translation) or, with None, from the rest pose aligned
        to the trunk, smoothed towards ``previous`` (the last frame's solution; None: no smoothing), its Huber
        weights in the first iteration taken where the pose has moved at least as far as ``motion`` (B, 6 + dof),
        the last frame's move: a warm start sits on the previous pose, where every weight is the quadratic one. With
        ``converge`` it stops early once the cost falls by less than ``cost_tolerance`` of itself, and starts no
        iteration after ``frame_budget_s``; always once no step is longer than ``tolerance``. Returns q (B, J),
        rotations (B, 3, 3), translations (B, 3) and the residuals (B, K) metres, NaN where a keypoint was not
        used."""
        c = self.config
        deadline = time.perf_counter() + c.frame_budget_s if converge and c.frame_budget_s is not None else np.inf
        q, rotation, translation = self._initial(y, weights) if start is None else (t.clone() for t in start)
        count, dof = q.shape
        posture = torch.zeros(count, 6 + dof, dtype=torch.float64)
        posture[:, 6:] = c.posture_weight
        away = torch.cat([torch.zeros(count, 6, dtype=torch.float64), q - self.rest], dim=1)
        damping = torch.full((count, 1), 1e-3, dtype=torch.float64)
        state = self._evaluate(y, weights, q, rotation, translation, previous)
        for _ in range(iterations):
            _, jacobian, error, cost = state
            robust = weights * _huber_weight(error.norm(dim=2), c.huber)
            J = jacobian.reshape(count, -1, 6 + dof)
            w = robust.repeat_interleave(3, dim=1)
            away[:, 6:] = q - self.rest
            prior, pull = posture, posture * away
            if previous is not None:  # towards the previous frame, each coordinate by its Huber weight
                deviation = self._deviation(q, rotation, translation, previous)
                moved = deviation.abs() if motion is None else torch.maximum(deviation.abs(), motion)
                motion = None  # the first iteration's only: from then on the pose has moved itself
                smoothing = c.smoothing * _huber_weight(moved, c.smoothing_huber)
                prior, pull = prior + smoothing, pull + smoothing * deviation
            H = torch.einsum("bni,bn,bnj->bij", J, w, J) + torch.diag_embed(prior)
            g = torch.einsum("bni,bn,bn->bi", J, w, error.reshape(count, -1)) + pull
            scaled = damping[:, :, None] * torch.diag_embed(H.diagonal(dim1=1, dim2=2) + 1e-9)
            step = -torch.linalg.solve(H + scaled, g)
            trial = apply_step(q, rotation, translation, step, self.lower, self.upper)
            trial_state = self._evaluate(y, weights, *trial, previous)
            better = trial_state[3] <= cost  # Levenberg-Marquardt: keep a step that lowers the cost, else damp more
            q, rotation, translation = (torch.where(_expand(better, a), a, b) for a, b in
                                        zip(trial, (q, rotation, translation)))
            state = tuple(torch.where(_expand(better, a), a, b) for a, b in zip(trial_state, state))
            damping = torch.where(better[:, None], damping * 0.3, damping * 10).clamp(1e-7, 1e7)
            if float(step.abs().max()) < c.tolerance:
                break
            if converge and (bool((better & (cost - state[3] <= c.cost_tolerance * cost)).all())
                             or time.perf_counter() > deadline):
                break
        residual = torch.where(weights > 0, state[2].norm(dim=2), torch.nan).numpy()
        return q, rotation, translation, residual

    def _deviation(self, q, rotation, translation, previous) -> torch.Tensor:
        """(B, 6 + dof): how far the estimate lies from the previous frame's pose: root translation (metres),
        root turn (radians) and q."""
        q_prev, r_prev, t_prev = previous
        return torch.cat([translation - t_prev, _vee(rotation @ r_prev.transpose(1, 2)), q - q_prev], dim=1)

    def _evaluate(self, y, weights, q, rotation, translation, previous):
        """Positions (B, K, 3), their Jacobian, the errors to the keypoints (B, K, 3) and the cost (B,)."""
        c = self.config
        positions, jacobian = self.landmarks.world(q, rotation, translation)
        error = positions - y
        cost = (weights * _huber(error.norm(dim=2), c.huber)).sum(dim=1)
        cost = cost + c.posture_weight * ((q - self.rest) ** 2).sum(dim=1)
        if previous is not None:
            deviation = self._deviation(q, rotation, translation, previous).abs()
            cost = cost + c.smoothing * _huber(deviation, c.smoothing_huber).sum(dim=1)
        return positions, jacobian, error, cost

    def landmark_positions(self, q: np.ndarray, root: np.ndarray) -> np.ndarray:
        """World positions (B, K, 3) of this fitter's keypoints on the body (at its estimated size) at q (B, J)
        and root poses (B, 4, 4): what a perfect tracker would report."""
        return self.landmarks.at(q, root)
