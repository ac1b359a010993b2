"""The authors' smoothness (the squared joint accelerations of the command, summed over an episode) and where it
comes from: split term by term so that the terms add up to the total.

A step's command is qdot_t = s_t u_t + b_t: u_t the sum of the controller's terms (``ControlStep.parts``: the
attraction and each obstacle's push), s_t the limits' common factor (``ControlStep.scale``), b_t the rest (a
joint held at its limit, the rate bound: ``ControlStep.residual``). Its change is then exactly

    qdot_t - qdot_{t-1} = sum_k s_{t-1} (u_{k,t} - u_{k,t-1}) + (s_t - s_{t-1}) u_t + (b_t - b_{t-1}),

and the squared norm of the change is that sum dotted with the change: each term's share is its own part of the
change dotted with the whole change (a share can be negative: a term that cancels another's jump). Knows no
simulator.
"""

from __future__ import annotations

import numpy as np

RESCALING, RESIDUAL = "rescaling to the limits", "joints at a limit and the rate bound"


class Smoothness:
    """Sums the smoothness of a command stream, and its split, one control step at a time (``add``).

    Args:
        control_hz: the control rate; a change of the command over one period is an acceleration times 1 / hz.
    """

    def __init__(self, control_hz: float):
        self.hz = float(control_hz)
        self.total = 0.0
        self.terms: dict[str, float] = {}
        self.jumps: list[tuple[int, float]] = []  # (step, the squared acceleration of that step)
        self._last: tuple[np.ndarray, dict[str, np.ndarray], float, np.ndarray] | None = None
        self._steps = 0

    def add(self, qdot: np.ndarray, parts: dict[str, np.ndarray] | None = None, scale: float = 1.0,
            residual: np.ndarray | None = None) -> None:
        """One step's command qdot (dof,), its terms before rescaling (name -> (dof,)), the limits' factor and the
        residual (dof,) or None (``ControlStep``). A step without terms (a fail-safe stop) is all rescaling."""
        qdot = np.asarray(qdot, dtype=np.float64)
        parts = {k: np.asarray(v, dtype=np.float64) for k, v in (parts or {}).items()}
        bounded = np.zeros_like(qdot) if residual is None else np.asarray(residual, dtype=np.float64)
        if not parts:  # a stop: the last terms scaled to 0, so that the drop is the rescaling's
            parts, scale = ({} if self._last is None else self._last[1]), 0.0
        self._steps += 1
        if self._last is not None:
            last_qdot, last_parts, last_scale, last_bounded = self._last
            change = (qdot - last_qdot) * self.hz
            squared = float(change @ change)
            self.total += squared
            self.jumps.append((self._steps - 1, squared))
            pieces = {name: last_scale * (parts.get(name, 0.0) - last_parts.get(name, 0.0))
                      for name in dict.fromkeys([*last_parts, *parts])}
            pieces[RESCALING] = (scale - last_scale) * sum(parts.values(), np.zeros_like(qdot))
            pieces[RESIDUAL] = bounded - last_bounded
            for name, piece in pieces.items():
                self.terms[name] = self.terms.get(name, 0.0) + float(np.asarray(piece) * self.hz @ change)
        self._last = (qdot, parts, scale, bounded)

    @property
    def steps(self) -> int:
        return self._steps

    def per_step(self, divisor: int | None = None) -> tuple[float, dict[str, float]]:
        """The total and the terms divided by ``divisor`` (default: the steps run less one, the changes counted)."""
        n = max(1, self._steps - 1 if divisor is None else divisor)
        return self.total / n, {k: v / n for k, v in self.terms.items()}
