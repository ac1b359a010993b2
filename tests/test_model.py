"""The LearnedField network, the field contract, the loss of eq. 4, and checkpoints."""

import json
import sys

import numpy as np
import pytest
import torch

from redsdf.errors import CheckpointError, InputError
from redsdf.training.loss import LossConfig, normal_terms, redsdf_loss, tangent_part
from redsdf.model import LearnedField, ReDSDFConfig, ReDSDFNet, checkpoint
from conftest import assert_close, assert_imports_none

SMALL = ReDSDFConfig(hidden=32, layers=3, branch=8, branch_from=2)


def _model(dof=0, config=SMALL, seed=0) -> LearnedField:
    torch.manual_seed(seed)
    net = ReDSDFNet(config, dof=dof)
    net.set_frame([0.1, -0.2, 0.3], 0.5, -np.ones(dof), np.ones(dof))
    return LearnedField(net, body_name="thing", joint_names=tuple(f"j{i}" for i in range(dof)),
                  metadata={"body": {"name": "thing", "fingerprint": "abc"}})


def test_far_field_is_distance_to_centre():
    model = _model()
    rng = np.random.default_rng(0)
    direction = rng.normal(size=(500, 3))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    x = model.centre + 200.0 * direction
    d, g = model.distance(x)
    assert_close(d / 200.0, np.ones(500), 1e-3, "relative far-field distance")
    assert_close(g, direction, 1e-3, "far-field gradient")


def test_gradient_matches_finite_differences():
    model = _model(dof=2)
    net = model.net.double()
    x = torch.tensor(np.random.default_rng(1).uniform(-0.5, 0.5, (20, 3)))
    q = torch.tensor(np.random.default_rng(2).uniform(-1, 1, (20, 2)))
    gradient = net(x, q).gradient
    eps = 1e-6
    for axis in range(3):
        step = torch.zeros(3, dtype=torch.float64)
        step[axis] = eps
        numeric = (net.blend(x + step, q)[0] - net.blend(x - step, q)[0]) / (2 * eps)
        assert_close(gradient[:, axis].detach(), numeric.detach(), 1e-6, f"d/dx{axis}")


def test_field_contract_numpy_torch_and_per_point_q():
    model = _model(dof=2)
    x = np.random.default_rng(3).normal(size=(7, 3))
    q = np.array([0.2, -0.4])
    d, g = model.distance(x, q)
    assert isinstance(d, np.ndarray) and d.shape == (7,) and g.shape == (7, 3)
    assert_close(model.distance_only(x, q), d, 1e-6, "distance_only vs distance")
    d_t, g_t = model.distance(torch.tensor(x), torch.tensor(q))
    assert isinstance(d_t, torch.Tensor)
    assert_close(d_t.numpy(), d, 1e-6, "torch vs numpy")
    per_point = np.tile(q, (7, 1))
    per_point[3] = [0.9, 0.9]
    d_batch, _ = model.distance(x, per_point)
    d_single, _ = model.distance(x[3:4], per_point[3])
    assert_close(d_batch[3], d_single[0], 1e-6, "batched q vs one row")
    assert_close(np.delete(d_batch, 3), np.delete(d, 3), 1e-6, "other rows unchanged")


@pytest.mark.parametrize("x, q, message", [
    (np.zeros((4, 2)), np.zeros(2), r"shape \(N, 3\), got \(4, 2\)"),
    (np.array([[0.0, np.nan, 0.0]]), np.zeros(2), "NaN or infinite"),
    (np.array([[0.0, np.inf, 0.0]]), np.zeros(2), "NaN or infinite"),
    (np.zeros((4, 3)), np.zeros(3), r"q must have shape \(2,\) or \(4, 2\)"),
    (np.zeros((4, 3)), None, "q is required"),
])
def test_bad_queries_raise_input_error(x, q, message):
    with pytest.raises(InputError, match=message):
        _model(dof=2).distance(x, q)


def test_normal_terms_vanish_when_aligned_and_pass_gradient_when_not():
    n = torch.nn.functional.normalize(torch.randn(50, 3, dtype=torch.float64), dim=1)
    aligned = 2.5 * n
    a, b = normal_terms(aligned, n)
    assert a.abs().max() < 1e-12 and b.abs().max() < 1e-12
    # Misaligned gradients: both terms positive, and both pass gradient to the gradient vector.
    g = (n + 0.3 * torch.randn(50, 3, dtype=torch.float64)).requires_grad_(True)
    a, b = normal_terms(g, n)
    assert (a > 0).all() and (b > 0).all()
    for term in (a.sum(), b.sum()):
        (grad,) = torch.autograd.grad(term, g, retain_graph=True)
        assert grad.abs().sum() > 1e-3, "normal term passes no gradient"
    # gradcheck the projection in float64, including an almost-aligned pair.
    u = torch.nn.functional.normalize(torch.randn(5, 3, dtype=torch.float64), dim=1)
    v = (u + 1e-4 * torch.randn(5, 3, dtype=torch.float64)).requires_grad_(True)
    assert torch.autograd.gradcheck(lambda v: tangent_part(v, u), (v,))


def test_normal_loss_reaches_network_weights():
    """The authors' SVD null space gave these terms zero gradient; ours must move the weights."""
    model = _model()
    net = model.net.train()
    x = torch.randn(64, 3)
    out = net(x, torch.zeros(64, 0))
    terms = redsdf_loss(out, out.distance.detach(), torch.nn.functional.normalize(torch.randn(64, 3), dim=1),
                        torch.ones(64), LossConfig(gamma=0.0))
    assert terms["distance"] == 0
    terms["total"].backward()
    first = net.hidden[0].weight.grad
    assert first is not None and first.abs().sum() > 0


def test_rho_penalty_in_metres_is_the_papers_and_in_body_units_vanishes_at_the_floor():
    x = torch.randn(10, 3)
    for units, low, high, penalty in (("metres", 0.5, 1.5, lambda rho: rho ** 2),
                                      ("body", 5.0, 10.0, lambda rho: (rho - 5.0) ** 2)):
        config = ReDSDFConfig(hidden=32, layers=3, branch=8, blend_units=units, rho_low=low, rho_high=high)
        out = _model(config=config).net(x, torch.zeros(10, 0))
        terms = redsdf_loss(out, out.distance, torch.nn.functional.normalize(out.gradient, dim=1), torch.ones(10),
                            LossConfig(gamma=0.02, normal_weight=0.0))
        assert_close(float(terms["rho"]), float(penalty(out.rho).mean()), 1e-6, f"rho penalty in {units}")
        assert (out.rho > low).all() and (out.rho < high).all() and (out.alpha > 1.0).all()


def test_untrained_blend_is_off_on_the_body_and_on_far_away():
    """In body units a new network starts with s ~ 0 within the bounding sphere and s ~ 1 at 20 radii (r = 0.5 m)."""
    net = _model().net
    direction = torch.nn.functional.normalize(torch.randn(200, 3), dim=1)
    centre = net.centre
    for radii, low, high in ((0.0, 0.0, 1e-3), (1.0, 0.0, 1e-3), (20.0, 0.999, 1.0)):
        x = centre + direction * 0.5 * radii
        s = net.blend_weight(x, torch.zeros(200, 0))
        assert (s >= low).all() and (s <= high).all(), (radii, s.min(), s.max())


def test_gradient_rows_give_the_same_numbers_for_fewer_rows():
    net = _model(dof=2).net.train()
    x, q = torch.randn(40, 3), torch.rand(40, 2)
    full = net(x, q)
    part = net(x, q, gradient_rows=15)
    assert part.gradient.shape == (15, 3) and part.distance.shape == (40,)
    torch.testing.assert_close(part.distance, full.distance)
    torch.testing.assert_close(part.gradient, full.gradient[:15])
    part.distance.sum().backward()  # the rows without a gradient still train the weights
    assert net.hidden[0].weight.grad.abs().sum() > 0
    none = net(x, q, gradient_rows=0)
    assert none.gradient.shape == (0, 3)


def test_checkpoint_round_trip_is_exact(tmp_path):
    model = _model(dof=2)
    checkpoint.save(model, tmp_path / "m", extra={"note": "x"})
    again = checkpoint.load(tmp_path / "m")
    for (k, a), (_, b) in zip(model.net.state_dict().items(), again.net.state_dict().items()):
        assert torch.equal(a, b), k
    x = np.random.default_rng(0).normal(size=(9, 3))
    from redsdf.model.fast import FastField
    from redsdf.model.field import LearnedField

    assert isinstance(again, FastField), "a loaded ReDSDF answers by the fused path"
    same_path = LearnedField(again.net, again.body_name, again.joint_names, again.metadata)
    np.testing.assert_array_equal(model.distance(x, np.zeros(2))[0], same_path.distance(x, np.zeros(2))[0])
    assert_close(again.distance(x, np.zeros(2))[0], model.distance(x, np.zeros(2))[0], 1e-5, "fused vs autograd")
    meta = json.loads((tmp_path / "m" / "model.json").read_text())
    assert meta["centre"] == pytest.approx([0.1, -0.2, 0.3]) and meta["input"]["joint_names"] == ["j0", "j1"]
    assert again.joint_names == ("j0", "j1") and again.metadata["note"] == "x"


def test_checkpoint_errors(tmp_path):
    checkpoint.save(_model(), tmp_path / "m")
    with pytest.raises(CheckpointError, match="models body 'thing', not 'human'"):
        checkpoint.load(tmp_path / "m", body="human")
    weights = tmp_path / "m" / "model.safetensors"
    weights.write_bytes(weights.read_bytes()[:1000])
    with pytest.raises(CheckpointError, match="truncated or corrupted"):
        checkpoint.load(tmp_path / "m")
    (tmp_path / "m" / "model.json").write_text("garbage")
    with pytest.raises(CheckpointError, match="corrupted"):
        checkpoint.load(tmp_path / "m")
    with pytest.raises(CheckpointError, match="not found"):
        checkpoint.load(tmp_path / "nothing")


def test_model_stage_imports_no_simulator_or_plotting():
    assert_imports_none(("redsdf", "redsdf.model", "redsdf.training.loss", "redsdf.training.train"), ("pybullet", "open3d", "matplotlib"))


def test_signed_normal_term_sees_the_sign_that_the_papers_ignores():
    from redsdf.training.loss import normal_term

    n = torch.tensor([[0.0, 0.0, 1.0]])
    for gradient, signed, paper in (([0.0, 0.0, 1.0], 0.0, 0.0), ([0.0, 0.0, -1.0], 4.0, 0.0),
                                    ([0.0, 0.0, 0.5], 0.25, 0.0), ([1.0, 0.0, 0.0], 2.0, 2.0)):
        g = torch.tensor([gradient])
        assert_close(float(normal_term(g, n, "signed")[0]), signed, 1e-6, f"signed {gradient}")
        assert_close(float(normal_term(g, n, "paper")[0]), paper, 1e-6, f"paper {gradient}")


def test_loss_takes_the_normal_term_over_the_gradient_rows_only():
    net = _model().net.train()
    x = torch.randn(30, 3)
    normal = torch.nn.functional.normalize(torch.randn(30, 3), dim=1)
    out = net(x, torch.zeros(30, 0), gradient_rows=10)
    config = LossConfig(normal_weight=0.5, eikonal_weight=0.25, gamma=0.0)
    terms = redsdf_loss(out, out.distance.detach(), normal, torch.ones(30), config)
    expected_normal = ((out.gradient - normal[:10]) ** 2).sum(dim=1).mean()
    expected_eikonal = ((out.gradient.norm(dim=1) - 1) ** 2).mean()
    assert_close(float(terms["normal"].detach()), float(expected_normal.detach()), 1e-6, "normal term")
    assert_close(float(terms["eikonal"].detach()), float(expected_eikonal.detach()), 1e-6, "eikonal term")
    assert_close(float(terms["total"].detach()), float((0.5 * expected_normal + 0.25 * expected_eikonal).detach()), 1e-6, "total")
    none = redsdf_loss(net(x, torch.zeros(30, 0), gradient_rows=0), out.distance.detach(), normal, torch.ones(30),
                       config)
    assert "normal" not in none and "eikonal" not in none


def test_checkpoints_from_before_the_blend_units_load_in_metres(tmp_path):
    config = ReDSDFConfig(hidden=32, layers=3, branch=8, blend_units="metres", rho_low=0.5, rho_high=1.5,
                          radial_prior=False)
    model = _model(config=config)
    checkpoint.save(model, tmp_path / "m")
    meta = json.loads((tmp_path / "m" / "model.json").read_text())
    for key in ("blend_units", "radial_prior", "alpha_init"):  # as an old file has it
        meta["architecture"].pop(key)
    (tmp_path / "m" / "model.json").write_text(json.dumps(meta))
    again = checkpoint.load(tmp_path / "m")
    assert again.net.config.blend_units == "metres" and not again.net.config.radial_prior
    x = torch.randn(20, 3)
    torch.testing.assert_close(again.net.value(x, torch.zeros(20, 0)), model.net.value(x, torch.zeros(20, 0)))


def test_relative_distance_term_divides_by_the_target_plus_the_floor():
    net = _model().net.train()  # length scale 0.5 m
    x = torch.randn(6, 3)
    out = net(x, torch.zeros(6, 0), gradient_rows=0)
    target = torch.tensor([0.0, 0.01, -0.02, 0.5, 1.0, 2.0])
    terms = redsdf_loss(out, target, torch.zeros(6, 3), torch.ones(6), LossConfig(distance_floor=0.02, length=0.5))
    expected = (((target - out.distance) / (target.abs() + 0.01)) ** 2).mean()
    assert_close(float(terms["distance"].detach()), float(expected.detach()), 1e-6, "relative distance term")


def test_absolute_distance_term_is_the_mean_absolute_error():
    net = _model().net.train()
    out = net(torch.randn(5, 3), torch.zeros(5, 0), gradient_rows=0)
    target = torch.tensor([0.0, 0.01, -0.02, 0.5, 1.0])
    terms = redsdf_loss(out, target, torch.zeros(5, 3), torch.ones(5), LossConfig(distance_norm="absolute"))
    assert_close(float(terms["distance"].detach()), float((target - out.distance).abs().mean().detach()), 1e-6,
                 "absolute distance term")
