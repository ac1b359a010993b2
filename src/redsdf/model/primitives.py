"""Exact signed distances of simple shapes through the Field contract: the table of the shared workspace."""

from __future__ import annotations

import numpy as np
import torch

from redsdf.model.field import Field


class BoxField(Field):
    """Signed distance to an axis-aligned box, closed form: positive outside, the distance to the nearest face
    inside (negative).

    Args:
        centre: (3,) metres, in the frame the queries come in.
        half_extents: (3,) metres, all positive.
    """

    def __init__(self, centre, half_extents, name: str = "box"):
        half = np.asarray(half_extents, dtype=np.float64)
        if half.shape != (3,) or not (half > 0).all():
            raise ValueError(f"half_extents must be 3 positive lengths, got {half_extents}")
        self.body_name = name
        self._centre = torch.tensor(np.asarray(centre, dtype=np.float64), dtype=torch.float32)
        self._half = torch.tensor(half, dtype=torch.float32)

    def _query(self, x: torch.Tensor, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        offset = x - self._centre
        gap = offset.abs() - self._half  # per axis: how far outside each slab
        outside = gap.clamp(min=0)
        outside_length = outside.norm(dim=1)
        inside = gap.max(dim=1)
        distance = outside_length + inside.values.clamp(max=0)
        sign = torch.where(offset >= 0, 1.0, -1.0)
        # outside: towards the nearest point; inside: out through the nearest face
        face = torch.zeros_like(x).scatter_(1, inside.indices[:, None], 1.0)
        direction = torch.where((outside_length > 0)[:, None], outside / outside_length.clamp_min(1e-12)[:, None],
                                face)
        return distance, direction * sign
