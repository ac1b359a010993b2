"""One field asked within its range, another of the same body beyond it.

A single network d(x, q) (``LearnedField``, ``FastField``) learned q only over the poses it was trained on, and
refuses the rest (``Field.joint_limits``). A per-link field of the same body (``LinkField``) has no such range:
q enters it through exact kinematics alone, so it answers anywhere within the body's own joint limits. Inside a
controller a refusal is a fail-safe stop; ``WithFallback(network, per_link)`` asks the network where it may and
the per-link field where it may not, and counts how often that was, so that an experiment can report it.
"""

from __future__ import annotations

import logging
from typing import Callable

import numpy as np
import torch

from redsdf.model.field import Field

log = logging.getLogger(__name__)
_TOLERANCE = 1e-6  # radians or metres past a limit still inside, as Field's own check


class WithFallback(Field):
    """``primary`` within its joint limits, ``fallback`` outside them, through the Field contract.

    The wrapper accepts every q the fallback accepts (its ``joint_limits``); a query whose configurations all lie
    within the primary's limits is the primary's alone. Others go, point by point, to the fallback, and count:
    ``fallbacks`` is the number of queries the fallback answered (all or some of their points), and the first of
    them is logged (one warning per wrapper). ``conservative`` queries subtract the larger of the two safety
    margins, so that either answer stays conservative.

    Args:
        primary: the field to ask first, a network conditioned on q with its trained range as joint_limits.
        fallback: a field of the same body (same body name and joints) whose range holds the primary's.
    """

    def __init__(self, primary: Field, fallback: Field):
        if primary.body_name != fallback.body_name or tuple(primary.joint_names) != tuple(fallback.joint_names):
            raise ValueError(f"a fallback must model the same body with the same joints: '{primary.body_name}' "
                             f"({primary.dof} joints) and '{fallback.body_name}' ({fallback.dof} joints)")
        self.primary, self.fallback = primary, fallback
        self.body_name, self.joint_names = primary.body_name, tuple(primary.joint_names)
        self.joint_limits = fallback.joint_limits
        self.safety_margin = max(primary.safety_margin, fallback.safety_margin)
        self.metadata = getattr(primary, "metadata", {})
        self.fallbacks = 0
        self._limits = None if primary.joint_limits is None else torch.as_tensor(
            np.asarray(primary.joint_limits, dtype=np.float64), dtype=torch.float32)  # (dof, 2)

    @property
    def centre(self) -> np.ndarray:
        """(3,) the primary's x_c, metres."""
        return self.primary.centre

    def _query(self, x: torch.Tensor, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self._route(x, q, lambda field, x, q: field._query(x, q))

    def _query_distance(self, x: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
        return self._route(x, q, lambda field, x, q: field._query_distance(x, q))

    def _query_within(self, x: torch.Tensor, q: torch.Tensor, cutoff: float) -> tuple[torch.Tensor, torch.Tensor]:
        return self._route(x, q, lambda field, x, q: field._query_within(x, q, cutoff))

    def _query_rate(self, x: torch.Tensor, q: torch.Tensor, q_rate: torch.Tensor, cutoff: float):
        return self._route(x, q, lambda field, x, q: field._query_rate(x, q, q_rate, cutoff))

    def _inside(self, q: torch.Tensor) -> torch.Tensor:
        """(N,) bool: row n of q (N, dof) lies within the primary's limits."""
        if self._limits is None or q.shape[1] == 0:
            return torch.ones(len(q), dtype=torch.bool)
        limits = self._limits.to(q.device)
        return ((q >= limits[:, 0] - _TOLERANCE) & (q <= limits[:, 1] + _TOLERANCE)).all(dim=1)

    def _route(self, x: torch.Tensor, q: torch.Tensor, ask: Callable):
        """``ask(field, x, q)`` of the primary for the rows within its range and of the fallback for the rest,
        merged back in row order (a tensor, or a tuple of tensors, with rows first)."""
        inside = self._inside(q)
        if bool(inside.all()):
            return ask(self.primary, x, q)
        self._count(q, inside)
        if not bool(inside.any()):
            return ask(self.fallback, x, q)
        within, beyond = ask(self.primary, x[inside], q[inside]), ask(self.fallback, x[~inside], q[~inside])
        if isinstance(within, torch.Tensor):
            return _merged(inside, within, beyond)
        return tuple(_merged(inside, a, b) for a, b in zip(within, beyond))

    def _count(self, q: torch.Tensor, inside: torch.Tensor) -> None:
        if self.fallbacks == 0:
            row = int(torch.nonzero(~inside)[0])
            limits = self._limits.to(q.device)
            outside = (q[row] < limits[:, 0] - _TOLERANCE) | (q[row] > limits[:, 1] + _TOLERANCE)
            col = int(torch.nonzero(outside)[0])
            log.warning("q[%d] = %.4g of joint '%s' is outside the range [%.4g, %.4g] that '%s' was trained on: the "
                        "fallback field answers such queries (counted, this warning once)", col, float(q[row, col]),
                        self.joint_names[col], float(limits[col, 0]), float(limits[col, 1]), self.body_name)
        self.fallbacks += 1


def _merged(inside: torch.Tensor, within: torch.Tensor, beyond: torch.Tensor) -> torch.Tensor:
    """Rows of ``within`` where ``inside`` holds and of ``beyond`` elsewhere, in the original order."""
    merged = within.new_empty((len(inside),) + tuple(within.shape[1:]))
    merged[inside], merged[~inside] = within, beyond.to(within.dtype)
    return merged
