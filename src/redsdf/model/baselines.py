"""Baseline distance networks: DeepSDF and ECoMaNN, reimplemented from their papers.

Both speak the same forward contract as ``ReDSDFNet``: ``net(x, q)`` gives distance (N,) metres in the body
frame and its gradient (N, 3) by autograd, as a ``FieldOutput`` with alpha and rho None. They are what the
ReDSDF paper compares against (its Fig. 4 and 5): DeepSDF (Park et al., CVPR 2019) normalises the mesh into the
unit sphere and squashes its output with a tanh, so its distance saturates at the body's radius far away;
ECoMaNN (Sutanto et al., CoRL 2020) learns an implicit constraint function h(x) whose 0-level set is the surface
and which is only trained on a thin shell around it.

Section references: DeepSDF §4.1 ("Modeling SDFs with neural networks") and its supplementary architecture;
ECoMaNN's method (local PCA, data augmentation, losses) and its experiments for the network sizes.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
from torch import nn
from torch.nn.utils.parametrizations import weight_norm

from redsdf.model.field import FieldOutput, forward_with_gradient


class _FramedNet(nn.Module):
    """What the baselines share with ``ReDSDFNet``: the frame buffers, the input layout and the autograd gradient.

    Buffers (saved with the weights): ``centre`` (3,) metres, ``length`` metres (input scaling), ``q_low`` and
    ``q_high`` (dof,) joint limits used to scale q to [-1, 1]. Subclasses implement ``_distance``.
    """

    normalise: bool = True

    def __init__(self, dof: int = 0):
        super().__init__()
        if dof < 0:
            raise ValueError(f"dof must be >= 0, got {dof}")
        self.dof = dof
        self.register_buffer("centre", torch.zeros(3))
        self.register_buffer("length", torch.ones(()))
        self.register_buffer("q_low", -torch.ones(dof))
        self.register_buffer("q_high", torch.ones(dof))

    def set_frame(self, centre, length: float, q_low=None, q_high=None) -> None:
        """Store the centre (3,) metres, the length scale (metres) and the joint limits (dof,) with the model."""
        if not float(length) > 0:
            raise ValueError(f"length scale must be positive metres, got {length}")
        if self.dof and (q_low is None or q_high is None):
            raise ValueError(f"q_low and q_high are required for a network of {self.dof} joint values")
        self.centre.copy_(torch.as_tensor(centre, dtype=torch.float32))
        self.length.fill_(float(length) if self.normalise else 1.0)
        if self.dof:
            self.q_low.copy_(torch.as_tensor(q_low, dtype=torch.float32))
            self.q_high.copy_(torch.as_tensor(q_high, dtype=torch.float32))

    def features(self, x: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
        """(N, 3 + dof) network input from x (N, 3) metres and q (N, dof), laid out as in ``ReDSDFNet``."""
        if not self.normalise:
            return torch.cat([x, q], dim=1)
        q_scaled = 2 * (q - self.q_low) / (self.q_high - self.q_low).clamp_min(1e-9) - 1
        return torch.cat([(x - self.centre) / self.length, q_scaled], dim=1)

    def _distance(self, x: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
        """(N,) distance in metres; differentiable in x."""
        raise NotImplementedError

    def forward(self, x: torch.Tensor, q: torch.Tensor, create_graph: bool | None = None,
                gradient_rows: int | None = None) -> FieldOutput:
        """Distance (N,) metres and its gradient (G, 3) with respect to x (by autograd); alpha and rho are None.

        Args:
            x: (N, 3) query points, metres, body base frame.
            q: (N, dof) configuration in ``joint_names`` order ((N, 0) for a static body).
            create_graph: keep the gradient differentiable, as the normal terms of a loss need (default:
                ``self.training``). Without it the outputs are detached.
            gradient_rows: G, the gradient of the first G rows only (default: all); the rest pay no backward.
        """
        create_graph = self.training if create_graph is None else create_graph
        (distance,), gradient = forward_with_gradient(lambda a, b: (self._distance(a, b),), x, q, create_graph,
                                                      gradient_rows)
        return FieldOutput(distance=distance, gradient=gradient)

    def value(self, x: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
        """(N,) distance in metres without the gradient (what ``LearnedField.distance_only`` asks for)."""
        with torch.no_grad():
            return self._distance(x, q)


@dataclass
class DeepSDFConfig:
    """DeepSDF's network for one shape; defaults are the paper's (DeepSDF §4.1 and supplementary)."""

    hidden: int = 512  # width of every hidden layer (§4.1: "all internal layers are 512-dimensional")
    layers: int = 8  # number of hidden layers (§4.1: "eight fully connected layers"), ReLU after each
    skip_layer: int = 4  # hidden layer whose input is [features of the layer before, network input]
    # (supplementary architecture: the input is concatenated again at the fourth layer). As there, the layer
    # before it narrows to hidden - (3 + dof) so that the joined input is again ``hidden`` wide
    dropout: float = 0.0  # dropout probability after each hidden layer. §4.1 applies dropout to every layer
    # for the auto-decoder over many shapes; for one shape we leave it off (a departure, set it > 0 to follow)

    def __post_init__(self) -> None:
        if self.hidden < 1 or self.layers < 2:
            raise ValueError(f"need hidden >= 1 and layers >= 2, got hidden={self.hidden}, layers={self.layers}")
        if not 2 <= self.skip_layer <= self.layers:
            raise ValueError(f"skip_layer must be in 2..layers={self.layers} (layer 1 already sees the input), "
                             f"got {self.skip_layer}")
        if not 0 <= self.dropout < 1:
            raise ValueError(f"dropout must be in [0, 1), got {self.dropout}")

    def to_dict(self) -> dict:
        return asdict(self)


class DeepSDFNet(_FramedNet):
    """DeepSDF for one shape: f(x) = tanh(MLP((x - centre) / length)) * length, in metres.

    Every linear layer is weight-normalised (§4.1: batch norm was unstable, weight normalisation was used
    instead). No latent code: the auto-decoder's shape code has nothing to encode for a single shape, so the
    input is the normalised point (and q, scaled as in ``ReDSDFNet``, for an articulated body).
    ``set_frame(centre, radius)`` with the body's bounding-sphere centre and radius puts the shape in the unit
    sphere as DeepSDF's data preparation does (§5); the tanh then bounds the distance by ``length`` metres.
    """

    name = "deepsdf"
    normalise = True  # DeepSDF always works in the unit sphere

    def __init__(self, config: DeepSDFConfig, dof: int = 0):
        super().__init__(dof)
        self.config = config
        inputs = 3 + dof
        width = config.hidden
        if width <= inputs:
            raise ValueError(f"hidden={width} must exceed the input width 3 + dof = {inputs} for the skip layer")
        widths_out = [width] * config.layers
        widths_out[config.skip_layer - 2] = width - inputs  # layer skip-1 narrows; the join restores the width
        widths_in = [inputs] + widths_out[:-1]
        widths_in[config.skip_layer - 1] = width
        self.hidden = nn.ModuleList([weight_norm(nn.Linear(i, o)) for i, o in zip(widths_in, widths_out)])
        self.out = weight_norm(nn.Linear(width, 1))
        self.drop = nn.Dropout(config.dropout)

    def _distance(self, x: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
        inputs = self.features(x, q)  # (N, 3 + dof), unit-sphere coordinates
        h = inputs
        for index, layer in enumerate(self.hidden, start=1):
            if index == self.config.skip_layer:
                h = torch.cat([h, inputs], dim=1)  # (N, hidden)
            h = self.drop(torch.relu(layer(h)))
        return torch.tanh(self.out(h)).squeeze(1) * self.length  # normalised units -> metres


@dataclass
class ECoMaNNConfig:
    """ECoMaNN's implicit-function network for a surface (codimension 1, so h is a scalar)."""

    hidden: tuple[int, ...] = (36, 24, 18, 10)  # hidden widths (ECoMaNN's experiments on 3D data, also the
    # authors' training script); tanh after each (ECoMaNN's method), a linear output. The authors' code also
    # put batch norm before each tanh; we leave it out, since in training mode it couples the rows of a batch
    # and the field must be a function of each point alone
    normalise_inputs: bool = True  # feed (x - centre) / length and scale h back by length. ECoMaNN fed raw
    # coordinates of data of unit size (the unit sphere); normalising gives every body that setting

    def __post_init__(self) -> None:
        self.hidden = tuple(int(w) for w in self.hidden)
        if not self.hidden or min(self.hidden) < 1:
            raise ValueError(f"hidden must be a non-empty list of positive widths, got {self.hidden}")

    def to_dict(self) -> dict:
        return asdict(self)


class ECoMaNNNet(_FramedNet):
    """ECoMaNN's h(x): an MLP with tanh hidden layers whose 0-level set is the surface (ECoMaNN's method).

    Trained with ``redsdf.training.loss.ecomann_loss`` on ``redsdf.data.augment.ecomann_samples``, h is the signed offset
    along the normal within the augmented shell, in metres; outside the shell nothing constrains it, and the
    far field is whatever the tanh network extrapolates (the ReDSDF paper's point about this baseline).
    """

    name = "ecomann"

    def __init__(self, config: ECoMaNNConfig, dof: int = 0):
        super().__init__(dof)
        self.config = config
        self.normalise = config.normalise_inputs
        widths = (3 + dof,) + config.hidden
        self.hidden = nn.ModuleList([nn.Linear(i, o) for i, o in zip(widths[:-1], widths[1:])])
        self.out = nn.Linear(widths[-1], 1)

    def _distance(self, x: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
        h = self.features(x, q)
        for layer in self.hidden:
            h = torch.tanh(layer(h))
        return self.out(h).squeeze(1) * self.length
