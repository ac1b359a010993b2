"""The whole-body task of TIAGo++ (paper IV-B): the pybullet robot, an episode, a resumed experiment, the command."""

import json

import numpy as np
import pytest

from redsdf.cli import main
from redsdf.envs.wbc import HANDS, JOINTS, WholeBodyEnv, WholeBodyTaskConfig
from redsdf.experiments.methods import METHODS, parse_method
from redsdf.experiments.runner import choose_presets
from redsdf.experiments.wbc import WholeBodyExperimentConfig, _setup, run_episode, run_experiment, summarise

TIMINGS = ("distance_ms", "step_ms")


@pytest.fixture(scope="module")
def env():
    env = WholeBodyEnv()
    yield env
    env.close()


def test_only_adjacent_and_rigidly_joined_links_are_exempt(env):
    exempt = env.robot.exempt
    assert ("arm_left_1_link", "torso_lift_link") in exempt, "one joint apart"
    assert ("arm_left_6_link", "arm_left_tool_link") in exempt, "one joint apart through arm_left_7_link"
    assert ("torso_fixed_column_link", "torso_fixed_link") in exempt, "rigidly fixed together"
    for pair in (("arm_left_2_link", "torso_lift_link"), ("hand_left_palm_link", "hand_right_palm_link"),
                 ("arm_right_5_link", "torso_fixed_column_link"), ("head_2_link", "hand_right_palm_link")):
        assert tuple(sorted(pair)) not in exempt, f"{pair} can collide and must count"
    assert len(env.robot.link_names) <= 128, "pybullet holds at most 128 links"


def test_start_pose_is_free_and_targets_are_seeded_and_clear_of_the_robot(env):
    q, targets = env.reset(5)
    assert_q = np.abs(q - env.start_q).max()
    assert assert_q < 1e-6
    env.step(np.zeros(len(JOINTS)))
    assert env.robot.contacts() == [], "the start pose touches nothing"
    again = env.sample_targets(5)
    for side in HANDS:
        assert np.array_equal(targets[side], again[side]), "targets are a function of the seed"
    assert targets["left"][1] <= 0 <= targets["right"][1], "the authors' boxes: the arms cross"
    distance, _ = env._static_robot.exact(np.stack(list(targets.values())), np.zeros(1))
    assert (distance > env.config.clearance).all()


def test_a_collision_ends_the_episode_with_the_links_named(env):
    """Drive the right arm's elbow into the torso at full speed with no avoidance."""
    env.reset(0)
    qdot = np.zeros(len(JOINTS))
    qdot[JOINTS.index("arm_right_1_joint")] = 1.5  # swing the arm in front of the body
    qdot[JOINTS.index("arm_right_4_joint")] = 2.0  # fold the elbow
    for _ in range(240):
        result = env.step(qdot)
        if result.contacts:
            break
    assert result.contacts, "folding the arm into the body must be detected"
    assert all(c.depth >= 0 for c in result.contacts)


def test_an_episode_moves_both_hands_towards_their_targets():
    config = WholeBodyExperimentConfig(episodes=1, methods=("redsdf-task",),
                                       task=WholeBodyTaskConfig(episode_s=3.0))
    record = run_episode(_setup(config), "redsdf-task", 3, trace=True)
    errors = np.array(record["trace"]["hand_error_m"])
    assert record["faults"] == 0, record["first_fault"]
    assert (errors[-1] < errors[0] - 0.05).all(), f"hands did not approach their targets: {errors[0]} -> {errors[-1]}"
    assert np.isfinite(record["trace"]["nearest_m"]).all() and record["distance_ms"] > 0


def test_a_resumed_experiment_equals_an_uninterrupted_one(tmp_path):
    config = WholeBodyExperimentConfig(episodes=2, methods=("none", "spheres-task"),
                                       task=WholeBodyTaskConfig(episode_s=0.5))
    whole = run_experiment(config, tmp_path / "whole", workers=1, progress=False)
    assert [(r["method"], r["seed"]) for r in whole] == [("none", 0), ("spheres-task", 0), ("none", 1),
                                                         ("spheres-task", 1)]
    log = (tmp_path / "whole" / "episodes.jsonl").read_text().splitlines()
    part = tmp_path / "part"
    part.mkdir()
    (part / "episodes.jsonl").write_text("\n".join(log[:2]) + "\n" + log[2][: len(log[2]) // 2])  # cut mid-line
    (part / "setup.json").write_text((tmp_path / "whole" / "setup.json").read_text())
    resumed = run_experiment(config, part, workers=1, progress=False)

    def strip(records):
        return [{k: v for k, v in r.items() if k not in TIMINGS} for r in records]

    assert strip(resumed) == strip(whole)
    kept = [json.loads(line) for line in (part / "episodes.jsonl").read_text().splitlines()[:2]]
    assert strip(kept) == strip(whole[:2]), "finished episodes are kept, not rerun"
    with pytest.raises(Exception, match="another set-up"):
        run_experiment(WholeBodyExperimentConfig(episodes=1, methods=("none",)), part, workers=1, progress=False)


def test_summary_and_preset_choice_follow_their_definitions():
    def record(method, success, collision, error, smooth):
        return {"method": method, "success": success, "collision": collision, "final_error_m": error,
                "reach_time_s": 5.0, "smoothness": smooth, "distance_ms": 1.0, "step_ms": 2.0, "faults": 0}

    records = [record("redsdf:0.1:1", True, False, 0.01, 1.0), record("redsdf:0.1:1", True, True, 0.02, 99.0),
               record("redsdf:0.3:1", True, False, 0.01, 3.0), record("redsdf:0.3:1", False, False, 0.05, 5.0)]
    summary = summarise(records)
    assert summary["redsdf:0.1:1"]["success_rate"] == 1.0 and summary["redsdf:0.1:1"]["collisions"] == 1
    assert summary["redsdf:0.1:1"]["smoothness"][0] == 1.0, "smoothness over collision-free episodes only"
    assert summary["redsdf:0.3:1"]["final_error_cm"][0] == pytest.approx(3.0)
    assert choose_presets(summary) == {"redsdf": {"task": "redsdf:0.1:1", "cautious": "redsdf:0.3:1"}}
    weaker = summarise(records + [record("redsdf:0.05:1", False, False, 0.2, 1.0)])
    assert choose_presets(weaker)["redsdf"]["cautious"] == "redsdf:0.3:1", "cautious repels at least as strongly"


def test_every_method_parses_and_a_wrong_one_is_named():
    for method in METHODS:
        parse_method(method)
    assert parse_method("exact:0.2:1.5")[1].kappa == 0.2
    with pytest.raises(ValueError, match="unknown method 'redsdf-fast'"):
        parse_method("redsdf-fast")
    assert parse_method("redsdf-cautious+margin") == parse_method("redsdf-cautious")
    with pytest.raises(ValueError, match="only a learned field"):
        parse_method("spheres-task+margin")


def test_a_margin_method_queries_its_obstacles_conservatively():
    from redsdf.experiments.methods import WholeBodyControllers
    from redsdf.geometry.articulated import load_articulated

    builder = WholeBodyControllers(load_articulated("tiago"), 1 / 60, model="tiago-self-links")
    plain, careful = builder.controller("redsdf-cautious"), builder.controller("redsdf-cautious+margin")
    assert [o.conservative for o in plain.obstacles] == [False, False]
    assert [o.conservative for o in careful.obstacles] == [True, True]
    margin = careful.obstacles[0].field.safety_margin
    assert margin > 0 and careful.obstacles[1].field.safety_margin == margin, "the mirror keeps the margin"


def test_wbc_command_end_to_end(tmp_path, capsys):
    out = tmp_path / "wbc"
    code = main(["wbc", "--episodes", "1", "--methods", "none,redsdf-cautious", "--episode-seconds", "0.5",
                 "--workers", "1", "--quiet", "--out", str(out)])
    assert code == 0
    printed = capsys.readouterr().out
    assert "| Success rate |" in printed and "redsdf-cautious" in printed
    for name in ("episodes.jsonl", "episodes.csv", "table.md", "summary.json", "distributions.png",
                 "nearest_distance.png", "episode_strip.png"):
        assert (out / name).stat().st_size > 0, name
    assert main(["wbc", "--episodes", "1", "--methods", "bogus", "--out", str(tmp_path / "bad")]) == 2
    error = capsys.readouterr().err.strip().splitlines()
    assert len(error) == 1 and "unknown method 'bogus'" in error[0]


def test_simulated_contacts_agree_with_the_exact_mesh_check(env):
    """The simulation collides convex pieces of the same link meshes the distance models are built from: over random
    configurations its verdict matches the exact mesh self-collision check (ArticulatedBody.collisions) nearly
    always (pieces are within a few millimetres of the meshes, the check flags penetrations over 2 mm)."""
    body, robot = env.body, env.robot
    rng = np.random.default_rng(11)
    verdicts = []
    for q in rng.uniform(env.lower, env.upper, size=(24, len(JOINTS))):
        robot.reset(q)
        robot.p.performCollisionDetection(physicsClientId=robot.client)
        full = body.default_q.copy()
        full[[body.joint_names.index(n) for n in JOINTS]] = q
        meshes = [p for p in body.collisions(full) if tuple(sorted(p)) not in robot.exempt]
        verdicts.append((bool(robot.contacts()), bool(meshes)))
    assert sum(a == b for a, b in verdicts) >= 22, verdicts
    assert sum(b for _, b in verdicts) >= 3, "the sample must hold some collisions to compare"

