"""The training loop: it learns, it is reproducible, and an interrupted run resumes to the same result."""

import json

import numpy as np
import pytest
import torch

from redsdf.data.dataset import SurfaceDataConfig, build_static
from redsdf.errors import RedsdfError
from redsdf.evaluation.evaluate import EvalConfig, evaluate
from redsdf.model import ReDSDFConfig
from redsdf.training.train import TrainConfig, train

TINY = ReDSDFConfig(hidden=64, layers=3, branch=16, branch_from=2)


@pytest.fixture(scope="module")
def sphere_data(tmp_path_factory, sphere_body):
    return build_static(sphere_body, tmp_path_factory.mktemp("data") / "sphere",
                        SurfaceDataConfig(surface_points=4000, seed=0))


def _config(**overrides) -> TrainConfig:
    values = dict(epochs=3, steps_per_epoch=5, batch_size=512, val_rows=2000, model=TINY, progress=False)
    values.update(overrides)
    return TrainConfig(**values)


def test_training_learns_a_sphere(sphere_data, sphere_body, tmp_path):
    model = train(sphere_data, tmp_path / "m", _config(epochs=30, steps_per_epoch=20, lr=3e-3))
    report = evaluate(model, sphere_body, config=EvalConfig(near_points=3000, mid_points=1000, far_points=1000,
                                                            chamfer_resolution=0))
    log = json.loads((tmp_path / "m" / "training_log.json").read_text())
    assert log[-1]["val"]["mae"] < 0.2 * log[0]["val"]["mae"], (log[0]["val"], log[-1]["val"])
    # A 64-wide network after 600 small steps: centimetre-level, right sign almost everywhere near the surface.
    assert report["near"]["mae_mm"] < 10, report["near"]
    assert report["near"]["sign_accuracy"] > 0.9, report["near"]
    assert report["far"]["relative_error"] < 0.05, report["far"]


def test_training_is_reproducible_and_resumes_exactly(sphere_data, tmp_path):
    straight = train(sphere_data, tmp_path / "straight", _config())
    again = train(sphere_data, tmp_path / "again", _config())
    # Stopped by its time budget after the first step (max_minutes=0), within the first epoch, then run again:
    # it goes on from that step.
    train(sphere_data, tmp_path / "resumed", _config(max_minutes=0.0))
    first = json.loads((tmp_path / "resumed" / "training_log.json").read_text())
    assert [(e["epoch"], e["steps"]) for e in first] == [(1, 1)]
    resumed = train(sphere_data, tmp_path / "resumed", _config())
    for name, value in straight.net.state_dict().items():
        assert torch.equal(value, again.net.state_dict()[name]), f"not reproducible: {name}"
        assert torch.equal(value, resumed.net.state_dict()[name]), f"resume differs: {name}"
    log = json.loads((tmp_path / "resumed" / "training_log.json").read_text())
    assert [(e["epoch"], e["steps"]) for e in log] == [(1, 1), (1, 4), (2, 5), (3, 5)]


def test_resume_refuses_other_settings(sphere_data, tmp_path):
    train(sphere_data, tmp_path / "m", _config(max_minutes=0.0))
    with pytest.raises(RedsdfError, match="interrupted training of other data or settings"):
        train(sphere_data, tmp_path / "m", _config(lr=5e-4))


def test_checkpoint_records_data_hash_and_split(sphere_data, tmp_path):
    model = train(sphere_data, tmp_path / "m", _config(epochs=1))
    record = model.metadata["training"]
    assert record["data_hash"] == sphere_data.hash and record["split_by"] == "source"
    assert record["train_rows"] + record["val_rows"] + record["test_rows"] == len(sphere_data)
    assert model.metadata["body"]["name"] == "sphere"
    np.testing.assert_allclose(model.centre, np.zeros(3), atol=1e-6)


def test_init_starts_from_a_checkpoint_and_refuses_another_architecture(sphere_data, tmp_path):
    from redsdf.errors import CheckpointError
    from redsdf.model.redsdf import ReDSDFConfig

    first = train(sphere_data, tmp_path / "first", _config(epochs=1))
    # With a zero learning rate the second run keeps exactly the weights it started from.
    second = train(sphere_data, tmp_path / "second", _config(epochs=1, lr=0.0, init=str(tmp_path / "first")))
    for name, value in first.net.state_dict().items():
        assert torch.equal(value, second.net.state_dict()[name]), name
    with pytest.raises(CheckpointError, match="is not the one being trained"):
        train(sphere_data, tmp_path / "third", _config(epochs=1, init=str(tmp_path / "first"),
                                                       model=ReDSDFConfig(hidden=16, layers=3)))


def test_trained_blend_is_off_on_the_surface_and_hands_over_far_away(sphere_data, sphere_body, tmp_path):
    """Issue 9: s < 0.05 on the surface and > 0.95 where the centre distance takes over. That is at 20 radii, not
    5: the data reaches 5 r, and between 3 and 5 r ||x - x_c|| alone is 24 % off on the table (ReDSDFConfig)."""
    model = train(sphere_data, tmp_path / "m", _config(epochs=10, steps_per_epoch=20, lr=3e-3))
    report = evaluate(model, sphere_body, config=EvalConfig(near_points=1000, mid_points=500, far_points=500,
                                                            chamfer_resolution=0))
    blend = report["blend"]
    assert blend["surface"]["max"] < 0.05 and blend["1r"]["max"] < 0.05, blend
    assert blend["20r"]["min"] > 0.95, blend


def test_distance_only_loss_skips_the_gradient(sphere_data, tmp_path):
    """Issue 9: at normal weight 0 no gradient is built (no double backward); a share trains the others."""
    from redsdf.training.loss import LossConfig

    assert LossConfig(normal_weight=0.0).gradient_share == 0.0
    assert LossConfig(normal_share=0.25).gradient_share == 0.25
    assert LossConfig(normal_weight=0.0, eikonal_weight=0.1, normal_share=0.5).gradient_share == 0.5
    from redsdf.model import ReDSDFNet as net_type

    seen = []
    original = net_type.forward

    def spy(self, x, q, create_graph=None, gradient_rows=None):
        seen.append((len(x), gradient_rows))
        return original(self, x, q, create_graph, gradient_rows)

    net_type.forward = spy
    try:
        train(sphere_data, tmp_path / "zero", _config(epochs=1, steps_per_epoch=2,
                                                      loss=LossConfig(normal_weight=0.0)))
        train(sphere_data, tmp_path / "share", _config(epochs=1, steps_per_epoch=2,
                                                       loss=LossConfig(normal_share=0.25)))
    finally:
        net_type.forward = original
    steps = [s for s in seen if s[1] is not None]  # training steps; validation asks for every row's gradient
    assert steps == [(512, 0), (512, 0), (512, 128), (512, 128)], seen


def test_checkpoint_is_chosen_on_near_surface_validation_error(sphere_data, tmp_path):
    model = train(sphere_data, tmp_path / "m", _config(epochs=4))
    log = json.loads((tmp_path / "m" / "training_log.json").read_text())
    record = model.metadata["training"]
    near = [e["val"]["near_mae"] for e in log]
    assert record["selected_on"] == "near_mae" and record["best_epoch"] == 1 + int(np.argmin(near))
    assert record["best_val_score"] == pytest.approx(min(near))
    assert all("total" in e["val"] and "near_mae" in e["val"] for e in log)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_training_on_cuda_writes_a_cpu_checkpoint(tmp_path, sphere_body):
    from redsdf.data.dataset import SurfaceDataConfig, build_static

    dataset = build_static(sphere_body, tmp_path / "data", SurfaceDataConfig(surface_points=2000))
    model = train(dataset, tmp_path / "model", TrainConfig(epochs=2, steps_per_epoch=3, batch_size=256,
                                                           val_rows=1000, device="cuda", progress=False))
    assert next(model.net.parameters()).device.type == "cpu"
    assert model.metadata["training"]["best_epoch"] >= 1


def test_an_unavailable_device_is_refused():
    if torch.cuda.is_available():
        pytest.skip("CUDA is available here")
    with pytest.raises(ValueError, match="device 'cuda' is not available"):
        TrainConfig(device="cuda")
