"""The baselines DeepSDF and ECoMaNN: their data, their losses, their networks, and what each learns of a sphere."""

import json

import numpy as np
import pytest
import torch
from torch.nn.utils import parametrize

from redsdf.data.augment import deepsdf_samples, ecomann_samples, pca_normals, pca_step
from redsdf.training.loss import DeepSDFLossConfig, ECoMaNNLossConfig, deepsdf_loss, ecomann_loss
from redsdf.model.baselines import DeepSDFConfig, DeepSDFNet, ECoMaNNConfig, ECoMaNNNet
from redsdf.model.field import FieldOutput
from redsdf.data.surface import sample_dense
from conftest import assert_close

RADIUS = 0.3  # metres: the conftest sphere (icosphere, subdivisions 4, whose face centres sag 0.34 mm inside)
TINY_DEEPSDF = DeepSDFConfig(hidden=64, layers=6, skip_layer=4)


def _angles_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    a = a / np.linalg.norm(a, axis=1, keepdims=True)
    b = b / np.linalg.norm(b, axis=1, keepdims=True)
    return np.degrees(np.arccos(np.clip((a * b).sum(axis=1), -1.0, 1.0)))


def _fit(net, rows, loss, config, steps: int, batch: int = 1024, lr: float = 3e-3, seed: int = 0):
    """A plain Adam loop over random batches, as the shared training loop will call any of the baselines."""
    x, target, normal, weight = (torch.tensor(a, dtype=torch.float32)
                                 for a in (rows.x, rows.distance, rows.normal, rows.weight))
    q = torch.zeros(len(x), net.dof)
    optimiser = torch.optim.Adam(net.parameters(), lr=lr)
    schedule = torch.optim.lr_scheduler.CosineAnnealingLR(optimiser, steps, eta_min=0.05 * lr)
    generator = torch.Generator().manual_seed(seed)
    net.train()
    for _ in range(steps):
        pick = torch.randint(len(x), (batch,), generator=generator)
        terms = loss(net(x[pick], q[pick]), target[pick], normal[pick], weight[pick], config)
        optimiser.zero_grad(set_to_none=True)
        terms["total"].backward()
        optimiser.step()
        schedule.step()
    return net.eval()


def _frame(net, dof=0):
    net.set_frame([0.1, -0.2, 0.3], 0.5, -np.ones(dof), 2 * np.ones(dof))
    return net


# ---- the networks ----------------------------------------------------------------------------------------------

@pytest.mark.parametrize("make", [lambda dof: DeepSDFNet(TINY_DEEPSDF, dof),
                                  lambda dof: ECoMaNNNet(ECoMaNNConfig(), dof)], ids=["deepsdf", "ecomann"])
def test_forward_gradient_matches_finite_differences(make):
    torch.manual_seed(0)
    net = _frame(make(2), dof=2).double().eval()
    x = torch.tensor(np.random.default_rng(1).uniform(-0.5, 0.5, (20, 3)))
    q = torch.tensor(np.random.default_rng(2).uniform(-1, 2, (20, 2)))
    out = net(x, q)
    assert out.alpha is None and out.rho is None and out.distance.shape == (20,) and out.gradient.shape == (20, 3)
    eps = 1e-6
    for axis in range(3):
        step = torch.zeros(3, dtype=torch.float64)
        step[axis] = eps
        numeric = (net(x + step, q).distance - net(x - step, q).distance) / (2 * eps)
        assert_close(out.gradient[:, axis], numeric, 1e-6, f"d/dx{axis}")


@pytest.mark.parametrize("make", [lambda: DeepSDFNet(TINY_DEEPSDF, 2), lambda: ECoMaNNNet(ECoMaNNConfig(), 2)],
                         ids=["deepsdf", "ecomann"])
def test_frame_is_saved_with_the_weights_and_outputs_are_metres(make):
    torch.manual_seed(0)
    net = _frame(make(), dof=2).eval()
    state = net.state_dict()
    for name in ("centre", "length", "q_low", "q_high"):
        assert name in state, f"buffer {name} missing from the state dict: {sorted(state)}"
    torch.manual_seed(1)
    fresh = make()
    fresh.load_state_dict(state)
    x, q = torch.randn(9, 3), torch.rand(9, 2)
    assert torch.equal(fresh.eval()(x, q).distance, net(x, q).distance), "state dict round trip changed the output"
    # Training mode keeps the graph for the loss; create_graph=False gives detached outputs.
    net.train()
    out = net(x, q)
    assert out.distance.requires_grad and out.gradient.requires_grad
    out = net(x, q, create_graph=False)
    assert not out.distance.requires_grad and not out.gradient.requires_grad
    assert torch.equal(net.value(x, q), out.distance), "value() differs from forward's distance"


def test_deepsdf_has_weight_norm_everywhere_and_the_skip_at_layer_4():
    dof = 2
    net = DeepSDFNet(DeepSDFConfig(), dof=dof)  # the paper's size: 8 hidden layers of 512
    linears = [m for m in net.modules() if isinstance(m, torch.nn.Linear)]
    assert len(linears) == 9, f"expected 8 hidden layers and an output layer, got {len(linears)} linear layers"
    plain = [i for i, m in enumerate(linears) if not parametrize.is_parametrized(m, "weight")]
    assert not plain, f"linear layers without weight normalisation: {plain}"
    assert net.hidden[2].out_features == 512 - (3 + dof), "layer 3 should narrow to make room for the input"
    seen = {}
    net.hidden[3].register_forward_pre_hook(lambda module, args: seen.update(input=args[0]))
    _frame(net, dof=dof)
    x, q = torch.randn(5, 3), torch.rand(5, dof)
    net.eval()(x, q)
    assert seen["input"].shape == (5, 512)
    assert torch.equal(seen["input"][:, -(3 + dof):], net.features(x, q)), "layer 4 does not see the network input"


def test_configs_validate_and_round_trip():
    for config in (DeepSDFConfig(), ECoMaNNConfig(), DeepSDFLossConfig(), ECoMaNNLossConfig()):
        values = json.loads(json.dumps(config.to_dict()))
        assert type(config)(**values) == config
    with pytest.raises(ValueError, match="skip_layer must be in 2..layers=3"):
        DeepSDFConfig(layers=3, skip_layer=4)
    with pytest.raises(ValueError, match="must exceed the input width"):
        DeepSDFNet(DeepSDFConfig(hidden=4), dof=2)
    with pytest.raises(ValueError, match="positive widths"):
        ECoMaNNConfig(hidden=())
    with pytest.raises(ValueError, match="delta and length must be positive"):
        DeepSDFLossConfig(length=0.0)
    with pytest.raises(ValueError, match="q_low and q_high are required"):
        ECoMaNNNet(ECoMaNNConfig(), dof=1).set_frame([0, 0, 0], 1.0)


# ---- the losses -----------------------------------------------------------------------------------------------

def _ecomann_batch(sphere_body):
    points, normals = sample_dense(sphere_body, 300, seed=0)
    rows = ecomann_samples(points, normals, step=0.01, count_levels=3)
    return (torch.tensor(a, dtype=torch.float64) for a in (rows.distance, rows.normal, rows.weight))


def test_deepsdf_loss_is_zero_at_the_answer_and_passes_gradient_inside_its_band():
    target = torch.tensor([-0.5, -0.01, 0.0, 0.005, 0.02, 0.7], dtype=torch.float64)  # metres
    normal = torch.zeros(6, 3, dtype=torch.float64)
    weight = torch.ones(6, dtype=torch.float64)
    config = DeepSDFLossConfig(length=RADIUS)  # the band is delta * length = 3 cm
    assert float(deepsdf_loss(FieldOutput(target, normal), target, normal, weight, config)["total"]) == 0.0
    distance = (target + torch.tensor([0.1, 0.002, -0.003, 0.001, 0.004, 0.2], dtype=torch.float64)
                ).requires_grad_(True)
    terms = deepsdf_loss(FieldOutput(distance, normal), target, normal, weight, config)
    # In normalised units: |clamp(f / r) - clamp(s / r)| averaged over the 4 rows inside the band, /6 rows.
    expected = (0.002 + 0.003 + 0.001 + 0.004) / RADIUS / 6
    total = float(terms["total"].detach())
    assert abs(total - expected) < 1e-12, (total, expected)
    (grad,) = torch.autograd.grad(terms["total"], distance)
    inside = torch.tensor([False, True, True, True, True, False])
    assert (grad[inside].abs() > 0).all(), f"no gradient inside the band: {grad}"
    assert (grad[~inside] == 0).all(), f"gradient beyond the clamp, where both are clamped: {grad}"


def test_ecomann_loss_is_zero_at_the_answer_and_every_term_passes_gradient(sphere_body):
    target, normal, weight = _ecomann_batch(sphere_body)
    config = ECoMaNNLossConfig()
    exact = ecomann_loss(FieldOutput(target, normal), target, normal, weight, config)
    for name, value in exact.items():
        assert abs(float(value)) < 1e-12, f"{name} = {float(value):.3g} at the exact answer"
    # Sign-agnostic alignment, as in ECoMaNN: a gradient along -n costs nothing either.
    flipped = ecomann_loss(FieldOutput(target, -normal), target, normal, weight, config)
    assert float(flipped["normal_space"]) < 1e-12 and float(flipped["tangent_space"]) < 1e-12
    # ... and their norm-level variant accepts h = -s.
    unsigned = ecomann_loss(FieldOutput(-target, normal), target, normal, weight,
                            ECoMaNNLossConfig(signed_level=False))
    assert float(unsigned["level"]) < 1e-12

    rng = np.random.default_rng(0)
    distance = (target + 0.002 * torch.tensor(rng.normal(size=len(target)))).requires_grad_(True)
    gradient = (normal + 0.2 * torch.tensor(rng.normal(size=normal.shape))).requires_grad_(True)
    terms = ecomann_loss(FieldOutput(distance, gradient), target, normal, weight, config)
    values = {name: float(value.detach()) for name, value in terms.items()}
    for name, on in [("level", distance), ("reflection", distance), ("same_level", distance),
                     ("normal_space", gradient), ("tangent_space", gradient)]:
        assert values[name] > 0, f"{name} is zero off the answer"
        (grad,) = torch.autograd.grad(terms[name], on, retain_graph=True)
        assert grad.abs().max() > 1e-6, f"{name} passes no gradient: max |grad| = {float(grad.abs().max()):.3g}"
    # In codimension 1 both alignment terms are sin^2 of the angle, weighted as the authors' code averages them.
    sin2 = torch.tensor(np.sin(np.radians(_angles_deg(gradient.detach().numpy(), normal.numpy()))) ** 2)
    assert_close(values["normal_space"], float((2 / 3) * sin2.mean()), 1e-9, "normal-space term")
    assert_close(values["tangent_space"], float((1 / 3) * sin2.mean()), 1e-9, "tangent-space term")
    # A vanishing gradient has no direction to align: below gradient_floor (0.1) the terms fade as |g|^2 / 0.1^2.
    faint = ecomann_loss(FieldOutput(target, 0.01 * gradient.detach()), target, normal, weight, config)
    assert float(faint["normal_space"]) < 0.05 * values["normal_space"], (float(faint["normal_space"]), values)


# ---- the data -------------------------------------------------------------------------------------------------

def test_deepsdf_samples_follow_the_papers_noise_and_are_labelled_exactly(sphere_body):
    rows = deepsdf_samples(sphere_body, 4000, seed=0)
    assert len(rows) == 4000 and np.array_equal(rows.source, np.arange(4000)) and (rows.weight == 1).all()
    again = deepsdf_samples(sphere_body, 4000, seed=0)
    assert np.array_equal(rows.x, again.x), "not reproducible with the same seed"
    radial = np.linalg.norm(rows.x - sphere_body.centre, axis=1) - RADIUS
    assert_close(rows.distance, radial, 5e-4, "exact label vs the analytic sphere")
    assert_close(np.linalg.norm(rows.normal, axis=1), np.ones(4000), 1e-9, "unit gradient labels")
    near = 4000 - 200  # 5 % uniform rows at the end
    for k, variance in enumerate((0.0025, 0.00025)):
        sigma = np.sqrt(variance) * RADIUS  # the radial part of isotropic noise has the same std
        spread = rows.distance[k:near:2].std()
        assert abs(spread / sigma - 1) < 0.15, f"variance {variance}: std {spread:.4f} m, expected {sigma:.4f} m"
    uniform = rows.x[near:] - sphere_body.centre
    assert np.abs(uniform).max() <= RADIUS and np.abs(uniform).max() > 0.9 * RADIUS, "uniform rows fill the cube"


def test_pca_normals_on_a_sphere_are_the_position(sphere_body):
    points, normals = sample_dense(sphere_body, 3000, seed=0)
    estimated = pca_normals(points, reference=normals)
    angles = _angles_deg(estimated, points)  # on a sphere about the origin the normal is the position
    assert np.median(angles) < 2 and angles.max() < 8, (np.median(angles), angles.max())
    unsigned = pca_normals(points)
    assert_close(np.abs((unsigned * estimated).sum(axis=1)), np.ones(len(points)), 1e-9, "same lines, any sign")
    spacing = np.sqrt(4 * np.pi * RADIUS**2 / len(points))
    step = pca_step(points)
    assert 0.5 * spacing < step < 2 * spacing, f"epsilon {step:.4f} m vs point spacing {spacing:.4f} m"


def test_ecomann_samples_are_signed_levels_along_the_normals(sphere_body):
    points, normals = sample_dense(sphere_body, 500, seed=1)
    step, count = 0.05, 8  # levels to +-0.4 m: the deepest inner ones cross the centre of the 0.3 m sphere
    rows = ecomann_samples(points, normals, step, count)
    levels = np.unique(rows.distance)
    assert set(levels) <= set(step * np.arange(-count, count + 1)) and 0.0 in levels
    assert_close(rows.x, points[rows.source] + rows.distance[:, None] * normals[rows.source], 1e-12, "moved rows")
    assert (rows.weight == 1).all() and (np.bincount(rows.source) >= 1).all()
    assert levels.min() >= -RADIUS, f"rows past the centre were kept: level {levels.min()}"
    assert (rows.distance >= 0.35).sum() > 0.95 * 2 * len(points), "outside, (nearly) every level is kept"
    with pytest.raises(ValueError, match="step > 0"):
        ecomann_samples(points, normals, 0.0, 3)


# ---- what each learns -----------------------------------------------------------------------------------------

def test_deepsdf_learns_a_sphere_near_the_surface_and_saturates_far_away(sphere_body):
    torch.manual_seed(0)
    net = DeepSDFNet(TINY_DEEPSDF)
    net.set_frame(sphere_body.centre, sphere_body.radius)
    rows = deepsdf_samples(sphere_body, 20000, seed=0)
    _fit(net, rows, deepsdf_loss, DeepSDFLossConfig(length=float(net.length)), steps=300)

    # Within half its clamp band (|d| < 0.5 * delta * r = 15 mm) a 64-wide DeepSDF after 300 steps is at about
    # 1 mm mean error (measured over seeds 0-3: mean 0.8-1.1 mm, worst 4.4-7.8 mm, median gradient error 3 degrees).
    points, normals = sample_dense(sphere_body, 2000, seed=3)
    true = np.random.default_rng(5).uniform(-0.015, 0.015, 2000)
    out = net(torch.tensor(points + true[:, None] * normals, dtype=torch.float32), torch.zeros(2000, 0))
    error = np.abs(out.distance.numpy() - true)
    assert error.mean() < 2e-3 and error.max() < 1.2e-2, f"near-surface error mean {error.mean():.4f} m, " \
                                                         f"max {error.max():.4f} m"
    angles = _angles_deg(out.gradient.numpy(), normals)
    assert np.median(angles) < 6, f"median gradient error {np.median(angles):.1f} degrees"

    # Far away the tanh caps it at the length scale: at 5 m from the centre (4.7 m from the surface) DeepSDF
    # says at most r = 0.3 m. This is what the ReDSDF paper shows of it (IV-A, Fig. 4).
    direction = np.random.default_rng(6).normal(size=(50, 3))
    far = 5.0 * direction / np.linalg.norm(direction, axis=1, keepdims=True)
    d_far = net(torch.tensor(far, dtype=torch.float32), torch.zeros(50, 0)).distance.numpy()
    assert d_far.max() <= float(net.length) + 1e-6, f"far distance {d_far.max():.3f} m above tanh * r"
    assert (4.7 - d_far).min() > 4.0, "DeepSDF should not reach the true 4.7 m"


def test_ecomann_learns_the_sphere_as_a_level_set(sphere_body):
    points, normals = sample_dense(sphere_body, 3000, seed=0)
    estimated = pca_normals(points, reference=normals)  # ECoMaNN's own normals, signed by the sampled ones
    rows = ecomann_samples(points, estimated, pca_step(points), count_levels=9)
    torch.manual_seed(0)
    net = ECoMaNNNet(ECoMaNNConfig())
    net.set_frame(sphere_body.centre, sphere_body.radius)
    _fit(net, rows, ecomann_loss, ECoMaNNLossConfig(), steps=600)

    # The 0-level set along 500 rays, by bisection between 0.24 and 0.36 m: after 600 steps of the paper's
    # 36-24-18-10 tanh network it lies within about 2 mm of the sphere (measured over seeds 0-3: mean 0.9-2.2 mm,
    # worst 2.7-8.4 mm), and h is negative inside and positive outside (the field contract's sign).
    direction = sample_dense(sphere_body, 500, seed=7)[0]
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    u = torch.tensor(direction, dtype=torch.float32)
    lo, hi = torch.full((500,), 0.24), torch.full((500,), 0.36)

    def h(r):
        return net(u * r[:, None], torch.zeros(500, 0), create_graph=False).distance

    assert (h(lo) < 0).all() and (h(hi) > 0).all(), "h does not change sign from inside to outside"
    for _ in range(30):
        mid = (lo + hi) / 2
        positive = h(mid) > 0
        hi, lo = torch.where(positive, mid, hi), torch.where(positive, lo, mid)
    error = (lo.numpy() - RADIUS)
    assert np.abs(error).mean() < 4e-3 and np.abs(error).max() < 1.5e-2, (
        f"0-level set off the sphere by {np.abs(error).mean() * 1e3:.1f} mm mean, "
        f"{np.abs(error).max() * 1e3:.1f} mm worst")

    # grad h on the surface aligns with the true normal (measured over seeds 0-3: median 0.7-1.4, worst 1.8-4
    # degrees).
    out = net(torch.tensor(RADIUS * direction, dtype=torch.float32), torch.zeros(500, 0))
    angles = _angles_deg(out.gradient.numpy(), direction)
    assert np.median(angles) < 3 and angles.max() < 10, (np.median(angles), angles.max())
