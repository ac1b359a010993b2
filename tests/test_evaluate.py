"""The evaluation's bands on fields whose errors are known, so every number has an answer worked out by hand."""

import numpy as np
import pytest

from redsdf.evaluation.evaluate import EvalConfig, compare


def _truth(d_true: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    gradient = np.tile([0.0, 0.0, 1.0], (len(d_true), 1))
    return d_true, gradient


def test_a_constant_offset_gives_the_sign_misses_and_gradient_worked_out_by_hand():
    # Truth: 1 mm steps from -20 to +20 mm (41 points), the field is 6 mm too far everywhere and half as steep.
    d_true = np.arange(-20, 21) * 1e-3
    predicted = (d_true + 0.006, np.tile([0.0, 0.0, 0.5], (41, 1)))
    report = compare(predicted, _truth(d_true), EvalConfig())
    by = report["sign_accuracy_by_distance"]
    # |d| < 3 mm: -2..2 mm, 5 points; +6 mm turns all to positive: right for 0 (sign 0 vs + counts wrong), 1, 2.
    assert by["0-3mm"] == pytest.approx(2 / 5)
    # 3-10 mm: +-3..9 mm, 14 points; the negative ones from -3 to -5 become positive, -6 becomes 0: 7 + 3 right.
    assert by["3-10mm"] == pytest.approx((7 + 3) / 14)
    assert by["10-30mm"] == pytest.approx(1.0)  # -10..-20 +6 stays negative, +10..+20 positive
    # Truly inside by more than 5 mm: -6..-20 (15 points); called outside (> 0): none (-6 + 6 = 0 is not > 0).
    assert report["dangerous_misses"] == {"inside_points": 15, "share": 0.0}
    assert report["near"]["mae_mm"] == pytest.approx(6.0) and report["near"]["gradient_norm_mean"] == 0.5
    shifted = compare((d_true + 0.008, predicted[1]), _truth(d_true), EvalConfig())
    assert shifted["dangerous_misses"]["share"] == pytest.approx(2 / 15)  # -6 and -7 mm now read positive


def test_far_sub_bands_split_by_distance_from_the_centre_in_radii():
    radial = np.array([0.5, 1.5, 2.5, 3.5, 4.5, 6.0, 40.0])
    d_true = np.array([0.01, 0.4, 1.4, 2.4, 3.4, 4.9, 38.9])  # a unit ball: d = radial - 1 (the first is near)
    predicted = (d_true * 1.01, np.tile([0.0, 0.0, 1.0], (7, 1)))  # 1 % too far everywhere
    report = compare(predicted, _truth(d_true), EvalConfig(), radial)
    assert [report[b]["points"] for b in ("far_1_3r", "far_3_5r", "far_over_5r")] == [2, 2, 2]
    for band in ("far_1_3r", "far_3_5r", "far_over_5r", "far"):
        assert report[band]["relative_error"] == pytest.approx(0.01)


def test_safety_margin_is_the_quantile_of_the_overestimate_near_the_surface():
    from redsdf.evaluation.evaluate import safety_margin

    rng = np.random.default_rng(0)
    true = rng.uniform(-0.1, 0.3, 200_000)
    over = rng.uniform(-0.002, 0.008, len(true))  # a field up to 8 mm too far, uniformly
    margin = safety_margin(true + over, true, within=0.10, quantile=0.999)
    # Over the points within 10 cm the overestimate is uniform on [-2, 8] mm: its 99.9 % quantile is 7.99 mm.
    assert margin["metres"] == pytest.approx(0.00799, abs=5e-5)
    near = np.abs(true) < 0.1
    assert margin["points"] == near.sum()
    held = (true[near] >= (true + over)[near] - margin["metres"]).mean()
    assert held == pytest.approx(0.999, abs=5e-4)
    assert safety_margin(true - 0.01, true)["metres"] == 0.0  # a field that only underestimates needs none


def test_conservative_query_subtracts_the_recorded_margin():
    from redsdf.model import LearnedField, ReDSDFConfig, ReDSDFNet

    net = ReDSDFNet(ReDSDFConfig(hidden=16, layers=2, branch=4))
    field = LearnedField(net, "thing", metadata={"safety_margin": {"metres": 0.004}})
    x = np.random.default_rng(1).normal(size=(10, 3))
    plain, _ = field.distance(x)
    careful, _ = field.distance(x, conservative=True)
    np.testing.assert_allclose(careful, plain - 0.004, atol=1e-7)
    assert LearnedField(net, "thing").safety_margin == 0.0

