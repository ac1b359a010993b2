"""The ReDSDF network (paper III-A): an MLP blended into the distance to the body's centre far away."""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
from torch import nn

from redsdf.model.field import FieldOutput, forward_with_gradient


@dataclass
class ReDSDFConfig:
    """Architecture of the network; the paper's (III-A, Fig. 2) where the comments do not say otherwise."""

    hidden: int = 256  # width of every hidden layer. The paper's is 512 (III-A); on this project's CPU a 256-wide
    # network takes three times the steps in the same time (docs/training.md, table after 5 minutes: 3.29 against
    # 4.18 mm within 3 cm; 128 wide was better still there, not yet compared at 30 minutes)
    layers: int = 5  # number of hidden layers (III-A)
    branch: int = 32  # width of the layer that computes alpha and rho (III-A)
    branch_from: int = 2  # hidden layer whose features feed that branch (III-A: the second)
    blend_units: str = "body"  # "body": rho and 1/alpha in units of the length scale r (the body's bounding
    # radius), so one setting works for a 5 cm and a 5 m body; "metres": the paper's (III-A), and that of
    # checkpoints made before the units existed. In metres the paper's rho in (0.5, 1.5) m sits inside a 1 m
    # body, and eq. 4's gamma rho^2 has its minimum below the floor, so its gradient never vanishes: on the
    # shipped table it drove rho to its floor and alpha to its offset everywhere (s = 0.45 to 0.61 on the
    # surface, an inert blend). See ``rho_penalty``.
    rho_low: float = 5.0  # rho in (rho_low, rho_high) by a sigmoid and a bias (III-A); body radii by default.
    # The data reaches 5 r (far rows, SurfaceDataConfig.far_outer), and ||x - x_c|| alone is 24 % off between 3
    # and 5 r on the table (measured): the blend hands over to it beyond the data, where only it is right
    rho_high: float = 10.0
    alpha_offset: float = 1.0  # alpha = softplus(.) + offset (III-A says softplus; the authors' code added 1).
    # In 1/r by default: s(r) <= sigmoid(-offset (rho_low - 1)) on the body's bounding sphere, so s stays ~0 on
    # the surface whatever the branch learns, and s(20 r) >= sigmoid(10 offset) far away
    alpha_init: float = 4.0  # alpha where training starts (the branch's output bias is set for it)
    radial_prior: bool = True  # f = sqrt(||x - x_c||^2 + r^2) + the network's output, so the network learns the
    # correction to the centre distance rather than the distance itself (a departure: the paper's f is the output
    # alone); the r^2 keeps it smooth at x_c, where ||x - x_c|| has a cone point, and vanishes far away. With
    # the blend off on the body (s ~ 0 there, body units), f has to make the whole ramp from 0 at the surface to
    # 4 r at 5 r on its own; with the prior it starts from it. Measured on a sphere (600 steps): 0.96 mm
    # near-surface MAE with the prior against 2.3 mm without (docs/training.md). False for old checkpoints
    blend: bool = True  # False: a plain MLP, d = f (the "without the sigma blend" ablation of issue 4)
    normalise_inputs: bool = True  # feed (x - x_c) / r and q scaled to [-1, 1]; departs from the paper, which
    # fed raw x: it makes the same architecture work for a 5 cm object and a 5 m one; f is scaled back by r

    def __post_init__(self) -> None:
        if self.hidden < 1 or self.layers < 2 or self.branch < 1:
            raise ValueError(f"need hidden >= 1, layers >= 2, branch >= 1; got {self.hidden}, {self.layers}, "
                             f"{self.branch}")
        if not 1 <= self.branch_from <= self.layers:
            raise ValueError(f"branch_from must be in 1..layers={self.layers}, got {self.branch_from}")
        if not 0 <= self.rho_low < self.rho_high:
            raise ValueError(f"need 0 <= rho_low < rho_high, got ({self.rho_low}, {self.rho_high})")
        if self.blend_units not in ("body", "metres"):
            raise ValueError(f"blend_units must be 'body' or 'metres', got '{self.blend_units}'")
        if not self.alpha_init > self.alpha_offset >= 0:
            raise ValueError(f"need alpha_init > alpha_offset >= 0, got {self.alpha_init}, {self.alpha_offset}")

    def to_dict(self) -> dict:
        return asdict(self)


class ReDSDFNet(nn.Module):
    """d_q(x) = (1 - s) f(x, q) + s ||x - x_c||, s = sigmoid(alpha (||x - x_c|| - rho)) (paper eq. 1-2).

    Buffers (saved with the weights): ``centre`` x_c (3,) metres, ``length`` r metres (input scaling),
    ``q_low`` and ``q_high`` (dof,) joint limits used to scale q.
    """

    def __init__(self, config: ReDSDFConfig, dof: int = 0):
        super().__init__()
        self.config = config
        self.dof = dof
        width = config.hidden
        self.hidden = nn.ModuleList(
            [nn.Linear(3 + dof, width)] + [nn.Linear(width, width) for _ in range(config.layers - 1)])
        self.f_out = nn.Linear(width, 1)
        self.branch = nn.Sequential(nn.Linear(width, config.branch), nn.ReLU(), nn.Linear(config.branch, 2))
        with torch.no_grad():
            if config.radial_prior:  # start near the field of a ball of radius r / 2 around x_c (zero where
                # sqrt(||x - x_c||^2 + r^2) = sqrt(1.25) r), so that even a short training has a 0-level set
                self.f_out.bias.fill_(-(1.25 ** 0.5))
            # Start at alpha = alpha_init and rho mid-range: a live blend, not a saturated one.
            self.branch[2].bias[0] = float(torch.log(torch.expm1(torch.tensor(config.alpha_init - config.alpha_offset))))
            self.branch[2].bias[1] = 0.0
        self.register_buffer("centre", torch.zeros(3))
        self.register_buffer("length", torch.ones(()))
        self.register_buffer("q_low", -torch.ones(dof))
        self.register_buffer("q_high", torch.ones(dof))

    def set_frame(self, centre, length: float, q_low=None, q_high=None) -> None:
        """Store x_c (3,) metres, the length scale r metres, and the joint limits (dof,) with the model."""
        self.centre.copy_(torch.as_tensor(centre, dtype=torch.float32))
        self.length.fill_(float(length) if self.config.normalise_inputs else 1.0)
        if self.dof:
            self.q_low.copy_(torch.as_tensor(q_low, dtype=torch.float32))
            self.q_high.copy_(torch.as_tensor(q_high, dtype=torch.float32))

    def features(self, x: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
        """(N, 3 + dof) network input from x (N, 3) metres and q (N, dof)."""
        if not self.config.normalise_inputs:
            return torch.cat([x, q], dim=1)
        q_scaled = 2 * (q - self.q_low) / (self.q_high - self.q_low).clamp_min(1e-9) - 1
        return torch.cat([(x - self.centre) / self.length, q_scaled], dim=1)

    name = "redsdf"

    @property
    def blend_scale(self) -> torch.Tensor:
        """Metres per unit of rho (and of 1/alpha): the length scale r in body units, 1 in metres."""
        return self.length if self.config.blend_units == "body" else torch.ones_like(self.length)

    def blend(self, x: torch.Tensor, q: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """Distance (N,) metres, alpha (N,), rho (N,) and the rho penalty (N,), without the gradient (the last
        three None without the blend).

        The penalty is what eq. 4's gamma weighs: rho^2 in metres (the paper's), (rho - rho_low)^2 in body units,
        whose gradient vanishes at the floor, so that the data and not the regulariser decide where rho sits.
        """
        h = self.features(x, q)
        branch_input = None
        for index, layer in enumerate(self.hidden, start=1):
            h = torch.relu(layer(h))
            if index == self.config.branch_from:
                branch_input = h
        f = self.f_out(h).squeeze(1) * self.length
        radius = torch.linalg.vector_norm(x - self.centre, dim=1)
        if self.config.radial_prior:
            f = f + torch.sqrt(radius.square() + self.length.square())
        if not self.config.blend:
            return f, None, None, None
        alpha, rho = self._alpha_rho(branch_input)
        s = self._weight(alpha, rho, radius)
        penalty = (rho - self.config.rho_low).square() if self.config.blend_units == "body" else rho.square()
        return (1 - s) * f + s * radius, alpha, rho, penalty

    def _alpha_rho(self, branch_input: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        alpha_raw, rho_raw = self.branch(branch_input).unbind(dim=1)
        alpha = nn.functional.softplus(alpha_raw) + self.config.alpha_offset
        rho = self.config.rho_low + (self.config.rho_high - self.config.rho_low) * torch.sigmoid(rho_raw)
        return alpha, rho

    def _weight(self, alpha: torch.Tensor, rho: torch.Tensor, radius: torch.Tensor) -> torch.Tensor:
        """s = sigmoid(alpha (||x - x_c|| / scale - rho)) (eq. 2), radius (N,) metres."""
        return torch.sigmoid(alpha * (radius / self.blend_scale - rho))

    def blend_weight(self, x: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
        """(N,) s of eq. 2, the weight of ||x - x_c|| in the distance (0 without the blend, where d = f)."""
        with torch.no_grad():
            if not self.config.blend:
                return torch.zeros(len(x))
            h = self.features(x, q)
            for layer in self.hidden[:self.config.branch_from]:
                h = torch.relu(layer(h))
            return self._weight(*self._alpha_rho(h), torch.linalg.vector_norm(x - self.centre, dim=1))

    def forward(self, x: torch.Tensor, q: torch.Tensor, create_graph: bool | None = None,
                gradient_rows: int | None = None) -> FieldOutput:
        """Distance, its gradient with respect to x (by autograd), alpha, rho and the rho penalty.

        ``create_graph`` (default: ``self.training``) keeps the gradient differentiable, which the normal terms
        of the loss need; ``gradient_rows`` G gives the gradient of the first G rows only ((G, 3); default all).
        """
        create_graph = self.training if create_graph is None else create_graph
        (distance, alpha, rho, penalty), gradient = forward_with_gradient(self.blend, x, q, create_graph,
                                                                          gradient_rows)
        return FieldOutput(distance=distance, gradient=gradient, alpha=alpha, rho=rho, rho_penalty=penalty)

    def value(self, x: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
        """(N,) distance without the gradient."""
        with torch.no_grad():
            return self.blend(x, q)[0]
