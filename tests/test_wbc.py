"""The whole-body task of TIAGo++ (paper IV-B): the pybullet robot, an episode, a resumed experiment, the command."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from redsdf.cli import main
from redsdf.envs.bullet import CONTACT_DEPTH
from redsdf.envs.wbc import HANDS, JOINTS, WholeBodyEnv, WholeBodyTaskConfig
from redsdf.experiments.methods import METHODS, parse_method, resolved_methods
from redsdf.experiments.runner import choose_presets
from redsdf.experiments.store import method_file, read_episodes
from redsdf.experiments.wbc import WholeBodyExperimentConfig, _setup, run_episode, run_experiment, summarise
from conftest import markdown_rows

TIMINGS = ("distance_ms", "step_ms", "distance_ms_mean", "distance_ms_p95", "step_ms_mean", "step_ms_p95")
SHORT_S = 0.25  # seconds: the resumed experiment's and the command's episodes, one set-up (one simulation) for both


def _short_setup() -> str:
    return _setup(WholeBodyExperimentConfig(episodes=1, task=WholeBodyTaskConfig(episode_s=SHORT_S)))


@pytest.fixture(scope="module")
def env() -> WholeBodyEnv:
    """The simulation the resumed experiment and the command run their episodes in (an experiment makes one per
    set-up and keeps it; every episode starts with a reset): built once for the module."""
    from redsdf.experiments.wbc import _scene

    return _scene(_short_setup())[0]


def test_only_links_one_joint_apart_rigidly_joined_or_touching_at_the_start_are_exempt(env):
    exempt = env.robot.exempt
    assert ("arm_left_1_link", "torso_lift_link") in exempt, "one joint apart"
    assert ("arm_left_6_link", "arm_left_tool_link") in exempt, "one joint apart through arm_left_7_link"
    assert ("torso_fixed_column_link", "torso_fixed_link") in exempt, "rigidly fixed together"
    assert ("head_1_link", "torso_lift_link") in exempt, "one held joint apart"
    assert ("base_link", "caster_back_left_2_link") in env.exempt_at_start, "two joints apart, touching at the start"
    assert set(env.exempt_at_start) <= exempt
    for pair in (("arm_left_2_link", "torso_lift_link"), ("hand_left_palm_link", "hand_right_palm_link"),
                 ("arm_right_5_link", "torso_fixed_column_link"), ("head_2_link", "hand_right_palm_link"),
                 ("arm_left_1_link", "head_2_link"), ("arm_right_2_link", "head_1_link")):  # the held head counts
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


def test_a_resumed_experiment_equals_an_uninterrupted_one(tmp_path):
    config = WholeBodyExperimentConfig(episodes=2, methods=("none", "spheres-task"),
                                       task=WholeBodyTaskConfig(episode_s=SHORT_S))
    whole = run_experiment(config, tmp_path / "whole", workers=1, progress=False)
    assert [(r["method"], r["seed"]) for r in whole] == [("none", 0), ("spheres-task", 0), ("none", 1),
                                                         ("spheres-task", 1)]
    part = tmp_path / "part"
    for method in ("none", "spheres-task"):
        log = method_file(tmp_path / "whole", method).read_text().splitlines()
        method_file(part, method).parent.mkdir(parents=True, exist_ok=True)
        method_file(part, method).write_text(log[0] + "\n" + log[1][: len(log[1]) // 2])  # seed 1 cut mid-line
    (part / "setup.json").write_text((tmp_path / "whole" / "setup.json").read_text())
    resumed = run_experiment(config, part, workers=1, progress=False)

    def strip(records):
        return [{k: v for k, v in r.items() if k not in TIMINGS} for r in records]

    assert strip(resumed) == strip(whole)
    kept = [json.loads(method_file(part, m).read_text().splitlines()[0]) for m in ("none", "spheres-task")]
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
    faster = summarise(records + [record("redsdf:0.3:2", True, False, 0.01, 9.0)])
    assert choose_presets(faster, holding_speed=2.0) == {"redsdf": {"task": "redsdf:0.3:2", "cautious": "redsdf:0.3:2"}}
    with pytest.raises(ValueError, match="no redsdf setting pushes at 3"):
        choose_presets(faster, holding_speed=3.0)


def test_tune_wbc_picks_from_a_folders_episodes_among_pushes_at_the_pids_cap(tmp_path):
    """``benchmarks/tune_wbc.py --picks-only`` runs nothing: a setting pushing at 0.8 m/s, below the PID's 2 m/s,
    is not picked however it scored; a folder without tuning episodes is refused in one line."""
    def record(method, seed, success):
        return {"method": method, "seed": seed, "success": success, "collision": False, "final_error_m": 0.01,
                "reach_time_s": 3.0, "smoothness": 1.0, "distance_ms": 1.0, "step_ms": 2.0, "faults": 0}

    rows = [record("perlink:0.05:0.8", s, True) for s in range(100000, 100003)]
    rows += [record("perlink:0.05:2.0", s, s != 100000) for s in range(100000, 100003)]
    rows += [record("perlink:0.08:2.0", s, s == 100002) for s in range(100000, 100003)]
    (tmp_path / "episodes.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    script = Path(__file__).parents[1] / "benchmarks" / "tune_wbc.py"
    done = subprocess.run([sys.executable, str(script), "--out", str(tmp_path), "--episodes", "3", "--picks-only"],
                          capture_output=True, text=True, check=True)
    picks = json.loads(done.stdout[done.stdout.index("\n{") + 1:])
    assert picks == {"perlink": {"task": "perlink:0.05:2.0", "cautious": "perlink:0.08:2.0"}}
    empty = subprocess.run([sys.executable, str(script), "--out", str(tmp_path / "none"), "--picks-only"],
                           capture_output=True, text=True)
    assert empty.returncode != 0 and "holds no tuning episodes" in empty.stderr


def test_every_method_parses_and_a_wrong_one_is_named():
    for method in METHODS:
        parse_method(method)
    assert parse_method("exact:0.2:1.5")[1].kappa == 0.2
    with pytest.raises(ValueError, match="unknown method 'redsdf-fast'"):
        parse_method("redsdf-fast")
    for learned in ("redsdf-cautious", "perlink-task", "perlink:0.05:0.8"):
        assert parse_method(learned + "+margin") == parse_method(learned)
    for unlearned in ("spheres-task+margin", "exact:0.05:0.8+margin"):
        with pytest.raises(ValueError, match="only a learned field"):
            parse_method(unlearned)


def _mean_and_interval(values) -> str:
    """"mean ± half-width" of a 95 % normal interval, as the tables print it."""
    values = np.asarray(values, dtype=float)
    return f"{values.mean():.2f} ± {1.96 * values.std(ddof=1) / np.sqrt(len(values)):.2f}"


def test_wbc_command_end_to_end(tmp_path, capsys, env):
    """Two seeds of two methods: the episodes ran on the seeded targets, and every number of the table is the one
    its records give (success, collisions, final error and reach time as mean ± 1.96 s / sqrt(n))."""
    out = tmp_path / "wbc"
    code = main(["wbc", "--episodes", "2", "--methods", "none,redsdf-cautious", "--episode-seconds", str(SHORT_S),
                 "--workers", "1", "--quiet", "--out", str(out)])
    assert code == 0
    printed = capsys.readouterr().out
    records = list(read_episodes(out).values())
    assert sorted((r["method"], r["seed"]) for r in records) == [("none", 0), ("none", 1), ("redsdf-cautious", 0),
                                                                 ("redsdf-cautious", 1)]
    for r in records:
        assert r["targets"] == {side: list(t) for side, t in env.sample_targets(r["seed"]).items()}
        assert r["success"] == (not r["collision"] and max(r["final_error_per_hand_m"].values()) < 0.03)
        assert r["final_error_m"] == pytest.approx(np.mean(list(r["final_error_per_hand_m"].values())), abs=1e-12)
    table = (out / "table.md").read_text()
    assert printed.startswith(table), "the command prints the table it wrote"
    rows = markdown_rows(table)
    for k, method in enumerate(("none", "redsdf-cautious")):
        mine = [r for r in records if r["method"] == method]
        assert rows["Episodes"][k] == "2"
        assert rows["Success rate"][k] == f"{100 * np.mean([r['success'] for r in mine]):.1f} %"
        assert rows["# collisions (any depth)"][k] == f"{sum(r['collision'] for r in mine)}/2"
        lenient = [r["one_mm_rule"] for r in mine]
        assert rows["# collisions, 1 mm rule (run on past shallower)"][k] == \
            f"{sum(r['collision'] for r in lenient)}/2"
        assert rows["Success rate, 1 mm rule"][k] == f"{100 * np.mean([r['success'] for r in lenient]):.1f} %"
        for strict, later in zip(mine, lenient):  # the 1 mm rule's episode is the strict one, run on
            assert later["steps"] >= strict["steps"] and (later["collision"] <= strict["collision"])
            assert strict["collision"] or later == {k: strict[k] for k in later}
        assert rows["Fail-safe stops (steps; episodes)"][k] == \
            f"{sum(r['faults'] for r in mine)}; {sum(r['faults'] > 0 for r in mine)}"
        assert rows["Final err. (cm)"][k] == _mean_and_interval([100 * r["final_error_m"] for r in mine])
        assert rows["Reach time (s)"][k] == _mean_and_interval([r["reach_time_s"] for r in mine])
    csv = (out / "episodes.csv").read_text().splitlines()
    assert csv[0].startswith("method,seed,success,collision,final_error_m") and len(csv) == 1 + len(records)
    for name in ("distributions.png", "nearest_distance.png", "episode_strip.png"):
        assert (out / name).stat().st_size > 10_000, name
    assert main(["wbc", "--episodes", "1", "--methods", "bogus", "--out", str(tmp_path / "bad")]) == 2
    error = capsys.readouterr().err.strip().splitlines()
    assert len(error) == 1 and "unknown method 'bogus'" in error[0]


def test_simulated_contacts_agree_with_the_exact_mesh_check(env):
    """The simulation collides convex pieces of the same link meshes the distance models are built from: over random
    configurations its verdict matches the exact mesh self-collision check (ArticulatedBody.collisions) nearly
    always (pieces stand up to 8 mm out of the meshes, benchmarks/collision_pieces.py; the check flags penetrations
    over 2 mm)."""
    body, robot = env.body, env.robot
    rng = np.random.default_rng(11)
    verdicts = []
    for q in rng.uniform(env.lower, env.upper, size=(24, len(JOINTS))):
        robot.reset(q)
        robot.p.performCollisionDetection(physicsClientId=robot.client)
        full = body.default_q.copy()
        full[[body.joint_names.index(n) for n in JOINTS]] = q
        meshes = [p for p in body.collisions(full) if tuple(sorted(p)) not in robot.exempt]
        verdicts.append((bool(robot.contacts(CONTACT_DEPTH)), bool(meshes)))
    assert sum(a == b for a, b in verdicts) >= 22, verdicts
    assert sum(b for _, b in verdicts) >= 3, "the sample must hold some collisions to compare"


# A scripted whole-body scene. From START_ARM (both arms alike, the first joint turned 0.7 rad inwards) the hands
# stand at (0.647, +-0.211, 0.7065) m, mirror images of each other through y = 0 (to 2 mm: TIAGo++'s URDF is
# not quite symmetric), touching nothing.
START_ARM = (0.7, 0.0, np.pi / 2, np.pi / 2, 0.0, 0.0, 0.0)


def _scripted(episode_s: float, x: float, y_left: float, z: float, model: str, **shaping) -> str:
    """The set-up of episodes whose targets are fixed: left hand (x, y_left, z), right hand (x, -y_left, z)."""
    task = WholeBodyTaskConfig(episode_s=episode_s, start_arm=START_ARM, target_x=(x, x), target_z=(z, z),
                               target_y={"left": (y_left, y_left), "right": (-y_left, -y_left)})
    return _setup(WholeBodyExperimentConfig(episodes=1, methods=("none",), task=task, model=model, **shaping))


CROSSING_S = 0.75
CROSSING = _scripted(CROSSING_S, 0.6, -0.1, 0.75, model="tiago-self-links")


def test_crossing_hands_collide_without_avoidance_and_not_with_it():
    """Each hand's target lies 0.1 m beyond the middle plane on the other hand's side, mirror images of each other:
    the two hands move as mirror images and so meet on the plane y = 0. Without avoidance the palms touch there;
    with ReDSDF (the per-link self-collision model, cautious preset) the arms keep apart for the whole episode."""
    setup = CROSSING
    steps = WholeBodyTaskConfig(episode_s=CROSSING_S).steps
    crossing = run_episode(setup, "none", 0, trace=True)
    assert crossing["collision"], "the hands must meet"
    hit = crossing["collision_detail"]
    assert hit["links"] == ["hand_left_palm_link", "hand_right_palm_link"] and hit["time_s"] < 0.6, hit
    errors = np.array(crossing["trace"]["hand_error_m"])
    assert np.abs(errors[:, 0] - errors[:, 1]).max() < 0.01, "the hands move as mirror images"
    kept_apart = run_episode(setup, "redsdf-cautious", 0, trace=True)
    assert not kept_apart["collision"] and kept_apart["steps"] == steps, kept_apart["collision_detail"]
    assert not kept_apart["success"] and kept_apart["faults"] == 0
    assert min(kept_apart["trace"]["nearest_m"]) > 0, "no point of interest read a distance inside the other arm"


def test_a_margin_method_queries_its_obstacles_conservatively():
    from redsdf.experiments.wbc import _scene

    builder = _scene(CROSSING)[1]  # its controllers' builder, the per-link model loaded for the crossing
    plain, careful = builder.controller("redsdf-cautious"), builder.controller("redsdf-cautious+margin")
    assert [o.conservative for o in plain.obstacles] == [False, False]
    assert [o.conservative for o in careful.obstacles] == [True, True]
    assert not careful.implicit and builder.controller("redsdf-cautious+margin+implicit").implicit
    assert resolved_methods(["perlink-task+implicit"])["perlink-task+implicit"]["implicit"]
    margin = careful.obstacles[0].field.safety_margin
    assert margin > 0 and careful.obstacles[1].field.safety_margin == margin, "the mirror keeps the margin"
    assert not careful.hold_integral and builder.controller("perlink-task+antiwindup").hold_integral
    assert resolved_methods(["none+antiwindup"])["none+antiwindup"]["antiwindup"]
    assert "by_part" not in resolved_methods(["redsdf-task"])["redsdf-task"], "older folders still match"
    assert resolved_methods(["redsdf-task+parts"])["redsdf-task+parts"]["by_part"]
    with pytest.raises(ValueError, match="push by part"):
        builder.controller("perlink-task+parts")
    per_link = builder.controller("perlink-task+margin")
    assert [o.conservative for o in per_link.obstacles] == [True, True], "the per-link field has a margin too"
    assert per_link.obstacles[0].field.safety_margin > 0


def test_a_push_weaker_than_the_pids_cap_lets_the_hands_meet():
    """Targets 3 cm either side of the middle plane, closer than the palms are wide: the PID drives each hand at
    its cap, 2 m/s, and a push of 0.8 m/s at contact cannot hold it, the palms touch in the approach; a push of
    2 m/s keeps them apart (why the presets push at least at the PID's cap)."""
    setup = _scripted(0.5, 0.6, 0.03, 0.75, model="tiago-self-links")
    weak = run_episode(setup, "perlink:0.05:0.8", 0)
    assert weak["collision"] and weak["collision_detail"]["robot_moving"], weak["collision_detail"]
    assert weak["collision_detail"]["links"] == ["hand_left_palm_link", "hand_right_palm_link"]
    assert weak["collision_detail"]["time_s"] < 0.25
    assert not run_episode(setup, "perlink:0.05:2.0", 0)["collision"]


REACH_S = 2.0
REACH = _scripted(REACH_S, 0.62, 0.2, 0.75, model="tiago-self-links")


def test_a_scripted_reach_succeeds_at_the_reach_time_its_trace_gives():
    """Targets a few centimetres from where the hands start, nothing in the way: the PIDs alone reach them, and the
    reach time is the step on which both hands have been within 3 cm for more than 10 consecutive steps."""
    task = WholeBodyTaskConfig(episode_s=REACH_S)
    record = run_episode(REACH, "none", 0, trace=True)
    assert record["success"] and not record["collision"] and record["faults"] == 0
    within = np.array(record["trace"]["hand_error_m"]).max(axis=1) < task.success_radius
    run = task.success_steps + 1
    first = next(k for k in range(len(within) - run + 1) if within[k:k + run].all())
    assert record["reach_time_s"] == pytest.approx((first + run) * task.dt)
    assert 0.2 < record["reach_time_s"] < 1.5, "a few centimetres at the PID's pace"


def test_command_shaping_reaches_every_whole_body_controller():
    """--combine, --profile and the rate bounds are the run's, for every method: each controller built
    for the set-up carries them, and the shaped per-link controller still reaches the scripted targets."""
    from redsdf.experiments.wbc import _scene

    setup = _scripted(REACH_S, 0.62, 0.2, 0.75, model="tiago-self-links", combine="faded", profile="smooth",
                      max_acceleration=20.0, max_jerk=2000.0)
    builder = _scene(setup)[1]
    for method in ("perlink-task", "spheres-cautious"):
        controller = builder.controller(method)
        assert controller.combine == "faded" and controller.repulsion.profile == "smooth"
        assert (controller.max_acceleration == 20.0).all() and (controller.max_jerk == 2000.0).all()
    assert run_episode(setup, "perlink-task", 0)["success"]
    with pytest.raises(ValueError, match="combine must be one of"):
        WholeBodyExperimentConfig(combine="median")
