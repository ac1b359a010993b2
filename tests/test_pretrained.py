"""The shipped models load by name, describe themselves, and still measure as their reports say."""

import json

import pytest

import redsdf
from redsdf.evaluation.evaluate import EvalConfig, evaluate
from redsdf.geometry.bodies import demo_body
from redsdf.model.checkpoint import PRETRAINED


@pytest.mark.parametrize("name", ["table", "human"])
def test_shipped_model_matches_its_report(name):
    model = redsdf.load(name)
    meta = json.loads((PRETRAINED / name / "model.json").read_text())
    body = demo_body(name)
    assert model.body_name == name and meta["body"]["fingerprint"] == body.fingerprint
    report = evaluate(model, body, config=EvalConfig(near_points=4000, mid_points=2000, far_points=2000,
                                                     chamfer_resolution=0, seed=3, beyond_points=0))
    recorded = meta["evaluation"]
    # Fresh points, fewer of them: within 30 % of the recorded figures.
    assert report["near"]["mae_mm"] < 1.3 * recorded["near"]["mae_mm"], (report["near"], recorded["near"])
    assert report["far"]["relative_error"] < 1.3 * recorded["far"]["relative_error"] + 1e-3
    assert report["near"]["sign_accuracy"] > recorded["near"]["sign_accuracy"] - 0.05


@pytest.mark.parametrize("name", ["tiago-self", "tiago-self-links", "human-urdf", "human-links"])
def test_shipped_articulated_model_matches_its_report(name):
    from redsdf.evaluation.evaluate import evaluate_configurations
    from redsdf.geometry.articulated import body_from_spec, sample_configurations

    model = redsdf.load(name)
    meta = json.loads((PRETRAINED / name / "model.json").read_text())
    body = body_from_spec(meta["body"]["spec"])
    assert body.fingerprint == meta["body"]["fingerprint"] and model.joint_names == body.joint_names
    configs, _ = sample_configurations(body, 6, seed=[5, 1_000_003])  # held out, and not the report's
    report = evaluate_configurations(model, body, configs, EvalConfig(near_points=6000, mid_points=1500,
                                                                      far_points=1500, chamfer_resolution=0, seed=3, beyond_points=0))
    recorded = meta["evaluation"]
    # Six fresh configurations against the report's 200: within 50 % of its figures.
    assert report["near"]["mae_mm"] < 1.5 * recorded["near"]["mae_mm"], (report["near"], recorded["near"])
    assert report["far"]["relative_error"] < 1.5 * recorded["far"]["relative_error"] + 1e-3


@pytest.mark.parametrize("name", ["human-links", "human-motion"])
def test_shipped_motion_model_matches_its_report(name):
    """The human on motion poses, on poses of a clip no model saw (seed 3000000): within the single network's
    accepted range, and anywhere within the URDF's for the per-link one (its report is over uniform poses)."""
    from redsdf.evaluation.evaluate import evaluate_configurations
    from redsdf.geometry.articulated import body_from_spec
    from redsdf.motion import PickPlaceConfig, PickPlaceGenerator, clip_poses

    model = redsdf.load(name)
    meta = json.loads((PRETRAINED / name / "model.json").read_text())
    body = body_from_spec(meta["body"]["spec"])
    clip = PickPlaceGenerator(PickPlaceConfig(duration_s=4.0)).clip(3_000_000)
    configs = clip_poses([clip], 6, seed=0)
    report = evaluate_configurations(model, body, configs, EvalConfig(near_points=6000, mid_points=1500,
                                                                      far_points=1500, chamfer_resolution=0, seed=3,
                                                                      beyond_points=0))
    recorded = meta["evaluation"]
    assert report["near"]["mae_mm"] < 1.5 * recorded["near"]["mae_mm"], (report["near"], recorded["near"])
