"""The distance-field contract: every model and the ground truth give distance and gradient for (x, q)."""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import NamedTuple

import numpy as np
import torch

from redsdf.errors import InputError
from redsdf.validation import check_points


class FieldOutput(NamedTuple):
    """What one forward pass of a learned field returns; the loss is a pure function of it and the batch."""

    distance: torch.Tensor  # (N,) metres, positive outside
    gradient: torch.Tensor  # (G, 3) d distance / d x of the first G rows (G = N unless fewer were asked for)
    alpha: torch.Tensor | None = None  # (N,) sharpness of the blend (ReDSDF only; in the units of ``rho``)
    rho: torch.Tensor | None = None  # (N,) switching radius (ReDSDF only; metres, or body radii: see ReDSDFConfig)
    rho_penalty: torch.Tensor | None = None  # (N,) what the loss's gamma weighs (ReDSDF only; ReDSDFNet.blend)


def forward_with_gradient(distance_fn, x: torch.Tensor, q: torch.Tensor, create_graph: bool,
                          gradient_rows: int | None = None) -> tuple[tuple, torch.Tensor]:
    """``distance_fn(x, q)`` (a tuple whose first item is the (N,) distance) and the gradient of the distance
    with respect to x for the first ``gradient_rows`` rows (all when None), by autograd.

    The two parts run as two forward passes, so rows without a gradient pay for no backward pass: a training
    step whose loss needs the gradient on a share of the rows only (the normal terms) costs accordingly.
    Without ``create_graph`` the outputs are detached.
    """
    n_grad = len(x) if gradient_rows is None else max(0, min(int(gradient_rows), len(x)))
    with torch.enable_grad():
        x_grad = x[:n_grad].detach().requires_grad_(True)
        outputs = distance_fn(x_grad, q[:n_grad])
        (gradient,) = torch.autograd.grad(outputs[0].sum(), x_grad, create_graph=create_graph) if n_grad \
            else (x.new_zeros(0, 3),)
    if n_grad < len(x):
        grad_context = torch.enable_grad() if create_graph else torch.no_grad()
        with grad_context:
            rest = distance_fn(x[n_grad:].detach(), q[n_grad:])
        outputs = tuple(None if a is None else torch.cat([a, b]) for a, b in zip(outputs, rest))
    if not create_graph:
        outputs = tuple(None if t is None else t.detach() for t in outputs)
    return outputs, gradient


RATE_STEP = 1e-3  # radians or metres: the largest joint step of the central difference in ``Field._query_rate``


class Field(ABC):
    """A signed distance field of a body in configuration q.

    Subclasses implement ``_query`` on float32 torch tensors; ``distance`` validates the input,
    broadcasts q, and returns the same kind of array it was given (numpy in, numpy out).
    """

    body_name: str = ""
    joint_names: tuple[str, ...] = ()
    joint_limits: np.ndarray | None = None  # (dof, 2) radians or metres; None: not checked
    safety_margin: float = 0.0  # metres subtracted by ``distance(..., conservative=True)``: for a learned field
    # the measured margin in its metadata (redsdf.evaluation.evaluate.safety_margin), 0 for the exact distance
    part_names: tuple[str, ...] = ()  # a field that is the minimum over parts (``parts``) names them; () for one

    @property
    def dof(self) -> int:
        return len(self.joint_names)

    def distance(self, x, q=None, conservative: bool = False, cutoff: float | None = None):
        """Signed distance and its gradient with respect to x.

        Args:
            x: (N, 3) query points, metres, in the body's base frame; numpy array or torch tensor.
            q: configuration in ``joint_names`` order (radians or metres per joint): (dof,) for all points,
               (N, dof) one per point, or None for a static body.
            conservative: subtract ``safety_margin`` metres, so that the answer is at most the true distance
               for all but the share of points the margin was measured to leave out.
            cutoff: metres; where the field is certainly farther than this, a field may answer with a cheaper
               value that is itself at least ``cutoff`` (a bounding sphere's distance): a controller that ignores
               everything beyond its kappa loses nothing. Nearer than the cutoff the answer is unchanged. None:
               the field's answer everywhere.
        Returns:
            distance (N,) metres, positive outside, and gradient (N, 3), as numpy arrays when x is numpy,
            torch tensors (on x's device) when x is a tensor.
        """
        x_t, q_t, as_torch = self._prepare(x, q)
        distance, gradient = self._query(x_t, q_t) if cutoff is None else self._query_within(x_t, q_t, cutoff)
        if conservative and self.safety_margin:
            distance = distance - self.safety_margin
        if as_torch:
            return distance, gradient
        return distance.detach().cpu().numpy(), gradient.detach().cpu().numpy()

    def parts(self, x, q=None, conservative: bool = False, cutoff: float | None = None):
        """Each part's own signed distance and gradient, for a field that is the minimum over parts
        (``part_names``: a per-link model's rigid groups, a sphere model's spheres).

        The minimum's gradient turns over at once where two parts are equally near (halfway between a person's
        hands); the parts' own gradients turn smoothly there. Same arguments as ``distance``; ``cutoff`` leaves a
        part out (inf) where it is certainly farther than that.
        Returns:
            distance (K, N) metres, K = len(part_names), inf where a part was left out, and gradient (K, N, 3);
            array kinds as for ``distance``. InputError for a field of one piece.
        """
        if not self.part_names:
            raise InputError(f"the field of '{self.body_name}' is one piece: it has no parts to answer by")
        x_t, q_t, as_torch = self._prepare(x, q)
        distance, gradient = self._query_parts(x_t, q_t, float("inf") if cutoff is None else cutoff)
        if conservative and self.safety_margin:
            distance = distance - self.safety_margin
        if as_torch:
            return distance, gradient
        return distance.detach().cpu().numpy(), gradient.detach().cpu().numpy()

    def _query_parts(self, x: torch.Tensor, q: torch.Tensor, cutoff: float) -> tuple[torch.Tensor, torch.Tensor]:
        """``parts`` on float32 tensors: (K, N) distance and (K, N, 3) gradient; fields with ``part_names``."""
        raise NotImplementedError

    def distance_rate(self, x, q, q_rate, conservative: bool = False, cutoff: float | None = None):
        """Distance, gradient and how fast the distance changes at fixed points as the body's joints move.

        Args:
            x: (N, 3) query points, metres, base frame (held still).
            q: (dof,) one configuration, ``joint_names`` order (radians or metres).
            q_rate: (dof,) the joints' velocities, rad/s or m/s.
            conservative, cutoff: as for ``distance``.
        Returns:
            distance (N,) metres, gradient (N, 3), and rate (N,) m/s, d distance / dt = (d distance / d q) q_rate:
            negative where the body closes on a point. Same array kinds as ``distance``.
        """
        x_t, q_t, as_torch = self._prepare(x, q)
        q_rate_t = torch.as_tensor(np.asarray(q_rate, dtype=np.float32).reshape(-1))
        if len(q_t) and not torch.equal(q_t, q_t[:1].expand_as(q_t)):
            raise InputError("distance_rate takes one configuration for all points")
        if q_rate_t.shape != (self.dof,) or not torch.isfinite(q_rate_t).all():
            raise InputError(f"q_rate must be {self.dof} finite joint velocities for body '{self.body_name}', got "
                             f"shape {tuple(q_rate_t.shape)}")
        distance, gradient, rate = self._query_rate(x_t, q_t, q_rate_t.to(x_t.device),
                                                    float("inf") if cutoff is None else cutoff)
        if conservative and self.safety_margin:
            distance = distance - self.safety_margin
        outputs = (distance, gradient, rate)
        return outputs if as_torch else tuple(t.detach().cpu().numpy() for t in outputs)

    def _query_rate(self, x: torch.Tensor, q: torch.Tensor, q_rate: torch.Tensor, cutoff: float
                    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``distance_rate`` on float32 tensors, q (N, dof) all one row; the rate by a central difference along
        q_rate (override with a closed form where there is one: ``LinkField``)."""
        distance, gradient = self._query(x, q) if cutoff == float("inf") else self._query_within(x, q, cutoff)
        speed = float(q_rate.abs().max()) if len(q_rate) else 0.0
        if speed == 0.0 or len(x) == 0:
            return distance, gradient, torch.zeros_like(distance)
        step = RATE_STEP / speed  # seconds: no joint moves more than RATE_STEP either way
        ahead = self._query_distance(x, q + step * q_rate)
        behind = self._query_distance(x, q - step * q_rate)
        return distance, gradient, (ahead - behind) / (2 * step)

    def distance_only(self, x, q=None):
        """The signed distance (N,) alone, for grids and slices; same arguments and array kinds as ``distance``."""
        x_t, q_t, as_torch = self._prepare(x, q)
        distance = self._query_distance(x_t, q_t)
        return distance if as_torch else distance.detach().cpu().numpy()

    def _prepare(self, x, q) -> tuple[torch.Tensor, torch.Tensor, bool]:
        """Validated float32 x (N, 3) and q (N, dof) on x's device, and whether x came as a tensor."""
        as_torch = isinstance(x, torch.Tensor)
        x_np = x.detach().cpu().numpy() if as_torch else x
        check_points(x_np)
        q_t = self._check_q(q, len(x_np))
        x_t = x.detach().float() if as_torch else torch.as_tensor(np.asarray(x_np, dtype=np.float32))
        return x_t, q_t.to(x_t.device), as_torch

    def _check_q(self, q, n: int) -> torch.Tensor:
        """q as an (n, dof) float32 tensor; raises InputError for a wrong length or non-finite values."""
        if q is None:
            if self.dof:
                raise InputError(f"q is required for body '{self.body_name}': expected {self.dof} joint values "
                                 f"({', '.join(self.joint_names)})")
            return torch.zeros(n, 0)
        q_np = q.detach().cpu().numpy() if isinstance(q, torch.Tensor) else np.asarray(q, dtype=np.float64)
        if q_np.ndim == 1:
            q_np = np.broadcast_to(q_np, (n, q_np.shape[0]))
        if q_np.ndim != 2 or q_np.shape != (n, self.dof):
            raise InputError(f"q must have shape ({self.dof},) or ({n}, {self.dof}) for body '{self.body_name}' "
                             f"({', '.join(self.joint_names) or 'a static body'}), got {np.shape(q)}: is it "
                             f"the configuration of another body?")
        if not np.isfinite(q_np).all():
            raise InputError("q has NaN or infinite values")
        if self.joint_limits is not None and len(q_np):
            low, high = self.joint_limits[:, 0] - 1e-6, self.joint_limits[:, 1] + 1e-6
            outside = (q_np < low) | (q_np > high)
            if outside.any():
                row, col = np.argwhere(outside)[0]
                raise InputError(f"q[{col}] = {q_np[row, col]:.4g} is outside the limits of joint "
                                 f"'{self.joint_names[col]}' [{self.joint_limits[col, 0]:.4g}, "
                                 f"{self.joint_limits[col, 1]:.4g}] that body '{self.body_name}' was trained on")
        return torch.from_numpy(np.array(q_np, dtype=np.float32))  # a copy: a broadcast view is read-only

    def _query_distance(self, x: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
        """(N,) distance; override where skipping the gradient is cheaper."""
        return self._query(x, q)[0]

    def _query_within(self, x: torch.Tensor, q: torch.Tensor, cutoff: float) -> tuple[torch.Tensor, torch.Tensor]:
        """``distance(..., cutoff=...)``: override where an answer beyond the cutoff can be cheaper."""
        return self._query(x, q)

    @abstractmethod
    def _query(self, x: torch.Tensor, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(N,) distance and (N, 3) gradient for float32 x (N, 3) and q (N, dof)."""


class LearnedField(Field):
    """A trained network of a named body, speaking the Field contract.

    The network maps x (N, 3) and q (N, dof) to a FieldOutput (``forward``) and to the distance alone
    (``value``); ReDSDF and the baselines all do.
    """

    def __init__(self, net: torch.nn.Module, body_name: str, joint_names: tuple[str, ...] = (),
                 metadata: dict | None = None):
        if net.dof != len(joint_names):
            raise ValueError(f"network takes {net.dof} joint values but {len(joint_names)} joint names were given")
        self.net = net.eval()
        self.body_name = body_name
        self.joint_names = tuple(joint_names)
        self.metadata = metadata or {}
        limits = self.metadata.get("body", {}).get("joint_limits")
        if limits is not None and len(limits) == len(self.joint_names) and self.joint_names:
            self.joint_limits = np.asarray(limits, dtype=np.float64).reshape(-1, 2)

    @property
    def safety_margin(self) -> float:
        """Metres: the margin measured when the model was evaluated (its metadata), 0 if it never was."""
        return float((self.metadata.get("safety_margin") or {}).get("metres") or 0.0)

    @property
    def centre(self) -> np.ndarray:
        """(3,) x_c in metres, as stored with the network."""
        return self.net.centre.detach().cpu().numpy().astype(float)

    def _query(self, x: torch.Tensor, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        out = self.net(x, q, create_graph=False)
        return out.distance, out.gradient

    def _query_distance(self, x: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
        return self.net.value(x, q)


class ExactField(Field):
    """The ground truth through the Field contract: the exact distance to a static Body (``ExactDistance``) or to
    an ArticulatedBody at q (its ``exact``), computed in float64 from the float32 points every field gets."""

    def __init__(self, body):
        self.body_name = body.name
        self.joint_names = tuple(body.joint_names)
        self.joint_limits = getattr(body, "limits", None) if self.joint_names else None
        if self.joint_names:
            self._exact = body.exact
        else:
            from redsdf.geometry.exact import ExactDistance

            static = ExactDistance(body)
            self._exact = lambda x, q: static(x)

    def _query(self, x: torch.Tensor, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        q_one = q[0].double().numpy() if self.joint_names else None
        if self.joint_names and len(q) and not torch.equal(q, q[:1].expand_as(q)):
            raise InputError("the exact distance takes one configuration for all points")
        distance, gradient = self._exact(x.double().numpy(), q_one)
        return torch.from_numpy(distance), torch.from_numpy(gradient)


class MirroredField(Field):
    """A field seen through a mirror: d'(x, q) = d(M x, q) with M the reflection through a plane of the base
    frame, and gradient M grad d.

    The paper's self-collision model of TIAGo++ (III-B) learns body + left arm; body + right arm at the same
    joint values is its mirror image through y = 0, so the left arm's points of interest query
    ``MirroredField(model)`` with the right arm's joints.
    """

    def __init__(self, field: Field, axis: int = 1):
        if axis not in (0, 1, 2):
            raise ValueError(f"axis must be 0, 1 or 2 (the plane x, y or z = 0), got {axis}")
        self.field = field
        self.safety_margin = field.safety_margin
        self.body_name = f"{field.body_name} mirrored"
        self.joint_names = field.joint_names
        self.joint_limits = field.joint_limits
        self._flip = torch.ones(3)
        self._flip[axis] = -1

    def _query(self, x: torch.Tensor, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        distance, gradient = self.field._query(x * self._flip.to(x.device), q)
        return distance, gradient * self._flip.to(x.device)

    def _query_distance(self, x: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
        return self.field._query_distance(x * self._flip.to(x.device), q)

    def _query_within(self, x: torch.Tensor, q: torch.Tensor, cutoff: float) -> tuple[torch.Tensor, torch.Tensor]:
        distance, gradient = self.field._query_within(x * self._flip.to(x.device), q, cutoff)
        return distance, gradient * self._flip.to(x.device)
