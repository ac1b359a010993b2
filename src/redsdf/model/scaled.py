"""A body's field asked for the body at another size: d_s(x, q) = s d(x / s, q) for the body scaled by s about its
base frame's origin (the default human's pelvis), the gradient unchanged; exact for any field of it."""

from __future__ import annotations

import numpy as np
import torch

from redsdf.errors import InputError
from redsdf.model.field import Field


class ScaledField(Field):
    """``field`` (any Field) for its body ``scale`` times larger about the base frame's origin."""

    def __init__(self, field: Field, scale: float):
        if not scale > 0:
            raise ValueError(f"scale must be positive, got {scale}")
        self.field, self.scale = field, float(scale)
        self.body_name, self.joint_names = field.body_name, tuple(field.joint_names)
        self.joint_limits = field.joint_limits
        self.safety_margin = field.safety_margin * self.scale  # a length, scaled with the body
        self.metadata = getattr(field, "metadata", {})

    @property
    def centre(self) -> np.ndarray:
        """(3,) x_c in metres, base frame: the field's, scaled."""
        return np.asarray(self.field.centre) * self.scale

    def _query(self, x: torch.Tensor, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        distance, gradient = self.field._query(x / self.scale, q)
        return self.scale * distance, gradient

    def _query_distance(self, x: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
        return self.scale * self.field._query_distance(x / self.scale, q)

    def _query_within(self, x: torch.Tensor, q: torch.Tensor, cutoff: float) -> tuple[torch.Tensor, torch.Tensor]:
        distance, gradient = self.field._query_within(x / self.scale, q, cutoff / self.scale)
        return self.scale * distance, gradient

    @property
    def part_names(self) -> tuple[str, ...]:
        return self.field.part_names

    def _query_parts(self, x: torch.Tensor, q: torch.Tensor, cutoff: float) -> tuple[torch.Tensor, torch.Tensor]:
        distance, gradient = self.field._query_parts(x / self.scale, q, cutoff / self.scale)
        return self.scale * distance, gradient

    def _query_rate(self, x: torch.Tensor, q: torch.Tensor, q_rate: torch.Tensor, cutoff: float):
        distance, gradient, rate = self.field._query_rate(x / self.scale, q, q_rate, cutoff / self.scale)
        return self.scale * distance, gradient, self.scale * rate


def for_body(field: Field, body) -> Field:
    """``field``, a model of the URDF's body, posed for ``body`` at its size (``ArticulatedBody.size``): the field
    itself for the URDF's own size, a per-link field scaled group by group (``LinkField.scaled``), any other by
    the uniform scale (``ScaledField``). InputError for per-segment ratios and a field that is not per-link."""
    scale, segments = getattr(body, "size", (1.0, {}))
    if scale == 1 and not segments:
        return field
    if hasattr(field, "scaled"):
        return field.scaled(scale, segments)
    if segments:
        raise InputError(f"a field of one network cannot take per-segment ratios ({', '.join(segments)}); use a "
                         f"per-link model of '{field.body_name}', or one scale")
    return ScaledField(field, scale)
