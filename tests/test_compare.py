"""The comparison command: every method and ablation trains, is evaluated alike, and lands in the table and grid."""

import json

import numpy as np
import pytest

from redsdf.cli import main
from conftest import markdown_rows
from redsdf.fitting.compare import VARIANTS, CompareConfig, train_config


def test_variants_change_only_what_they_name():
    base = train_config("redsdf", CompareConfig())
    assert train_config("redsdf-no-blend", CompareConfig()).model.blend is False
    assert train_config("redsdf-no-rho", CompareConfig()).loss.gamma == 0.0
    assert train_config("redsdf-no-normals", CompareConfig()).loss.normal_weight == 0.0
    assert train_config("redsdf-no-weights", CompareConfig()).loss.use_point_weights is False
    assert base.loss.gamma == 0.02 and base.model.blend is True
    assert train_config("deepsdf", CompareConfig()).method == "deepsdf"
    with pytest.raises(ValueError, match="unknown methods"):
        CompareConfig(methods=("redsdf", "nope"))


# The table's columns as a reader takes them from a report: (heading, value, format).
COLUMNS = (("MAE < 3 cm (mm)", lambda r: r["near"]["mae_mm"], "{:.2f}"),
           ("sign 3-10 mm", lambda r: 100 * r["sign_accuracy_by_distance"]["3-10mm"], "{:.1f} %"),
           ("dangerous misses", lambda r: 100 * r["dangerous_misses"]["share"], "{:.2f} %"),
           ("mean abs grad d < 3 cm", lambda r: r["near"]["gradient_norm_mean"], "{:.3f}"),
           ("MAE 3-30 cm (mm)", lambda r: r["mid"]["mae_mm"], "{:.2f}"),
           ("relative 1-3 r", lambda r: 100 * r["far_1_3r"]["relative_error"], "{:.2f} %"),
           ("relative 3-5 r", lambda r: 100 * r["far_3_5r"]["relative_error"], "{:.2f} %"),
           ("relative > 5 r", lambda r: 100 * r["far_over_5r"]["relative_error"], "{:.2f} %"))


def test_compare_tiny_writes_table_grid_and_one_model_per_method(tmp_path, capsys):
    """Every method on the same evaluation points, each row of the table its own report, and the one ranking a
    barely trained comparison knows: DeepSDF's tanh bounds its distance by the body's radius r, so beyond 5 r from
    the centre (true distance at least 4 r) its relative error is at least 3/4, while ReDSDF's blend hands the far
    field to ||x - x_c||."""
    out = tmp_path / "cmp"
    methods = ["redsdf", "redsdf-paper", "redsdf-no-blend", "deepsdf", "ecomann"]
    code = main(["compare", "table", "--out", str(out), "--tiny", "--minutes", "0.02", "--quiet",
                 "--methods", ",".join(methods)])
    assert code == 0, capsys.readouterr().err
    reports = json.loads((out / "compare.json").read_text())
    assert list(reports) == methods
    for name in methods:
        assert reports[name] == json.loads((out / name / "eval.json").read_text()), f"{name}: its own evaluation"
        assert (out / name / "model.json").exists() and (out / name / "pictures" / "slice_y.png").exists()
    for band in ("near", "mid", "far_1_3r", "far_3_5r", "far_over_5r"):
        counts = {reports[m][band]["points"] for m in methods}
        assert len(counts) == 1 and counts.pop() > 0, f"{band}: every method on the same points"
    rows = markdown_rows((out / "compare.md").read_text())
    assert list(rows) == methods
    for name in methods:
        expected = ["1", *(style.format(value(reports[name])) for _, value, style in COLUMNS)]
        chamfer = reports[name].get("chamfer_mm")
        expected.append("none" if chamfer is None else f"{chamfer:.2f}")
        assert rows[name] == expected, name
    assert reports["deepsdf"]["far_over_5r"]["relative_error"] >= 0.75
    assert reports["redsdf"]["far_over_5r"]["relative_error"] < 0.75
    assert (out / "compare_grid.png").stat().st_size > 10_000
    # Each augmentation and labelling made its own data once; the ablations share ReDSDF's.
    assert sorted(p.name for p in (out / "data").iterdir()) == ["deepsdf", "ecomann", "redsdf",
                                                                "redsdf-labels-level"]


def test_every_variant_has_a_valid_training_config():
    for name in VARIANTS:
        config = train_config(name, CompareConfig(), seed=3)
        assert config.seed == 3 and config.patience > 10**6, name


def test_compare_over_seeds_reports_mean_and_spread(tmp_path, capsys):
    """Two seeds: two trainings on the same points, and each cell the mean +- the sample standard deviation of
    their values."""
    out = tmp_path / "cmp"
    code = main(["compare", "table", "--out", str(out), "--tiny", "--minutes", "0.01", "--quiet",
                 "--methods", "redsdf", "--seeds", "0", "1"])
    assert code == 0, capsys.readouterr().err
    report = json.loads((out / "compare.json").read_text())["redsdf"]
    runs = report["seeds"]
    assert len(runs) == 2 and runs[0]["near"]["points"] == runs[1]["near"]["points"] > 0
    for k, run in enumerate(runs):
        assert run == json.loads((out / "redsdf" / f"seed-{k}" / "eval.json").read_text())
    assert runs[0]["near"]["mae_mm"] != runs[1]["near"]["mae_mm"], "another seed, another network"
    cells = markdown_rows((out / "compare.md").read_text())["redsdf"]
    assert cells[0] == "2"
    for (heading, value, style), cell in zip(COLUMNS, cells[1:]):
        values = [value(r) for r in runs]
        mean, spread = np.mean(values), abs(values[0] - values[1]) / np.sqrt(2)  # the std of two, ddof 1
        assert cell == style.format(mean).replace(" %", "") + " +- " + style.format(spread), heading
