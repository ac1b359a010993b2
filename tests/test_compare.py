"""The comparison command: every method and ablation trains, is evaluated alike, and lands in the table and grid."""

import json

import numpy as np
import pytest

from redsdf.cli import main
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


def test_compare_tiny_writes_table_grid_and_one_model_per_method(tmp_path, capsys):
    out = tmp_path / "cmp"
    methods = ["redsdf", "redsdf-paper", "redsdf-no-blend", "deepsdf", "ecomann"]
    code = main(["compare", "table", "--out", str(out), "--tiny", "--minutes", "0.02", "--quiet",
                 "--methods", ",".join(methods)])
    assert code == 0, capsys.readouterr().err
    reports = json.loads((out / "compare.json").read_text())
    assert list(reports) == methods
    for name in methods:
        assert reports[name]["near"]["points"] > 0 and np.isfinite(reports[name]["far"]["relative_error"])
        assert (out / name / "model.json").exists() and (out / name / "pictures" / "slice_y.png").exists()
    table = (out / "compare.md").read_text()
    assert all(f"| {name} |" in table for name in methods)
    assert (out / "compare_grid.png").stat().st_size > 10_000
    # Each augmentation and labelling made its own data once; the ablations share ReDSDF's.
    assert sorted(p.name for p in (out / "data").iterdir()) == ["deepsdf", "ecomann", "redsdf",
                                                                "redsdf-labels-level"]


def test_every_variant_has_a_valid_training_config():
    for name in VARIANTS:
        config = train_config(name, CompareConfig(), seed=3)
        assert config.seed == 3 and config.patience > 10**6, name


def test_compare_over_seeds_reports_mean_and_spread(tmp_path, capsys):
    out = tmp_path / "cmp"
    code = main(["compare", "table", "--out", str(out), "--tiny", "--minutes", "0.01", "--quiet",
                 "--methods", "redsdf", "--seeds", "0", "1"])
    assert code == 0, capsys.readouterr().err
    report = json.loads((out / "compare.json").read_text())["redsdf"]
    assert [r["near"]["points"] > 0 for r in report["seeds"]] == [True, True]
    assert (out / "redsdf" / "seed-0" / "model.json").exists() and (out / "redsdf" / "seed-1" / "model.json").exists()
    assert "+-" in (out / "compare.md").read_text()
