"""The shared workspace: the box field, moving obstacles in the controller, the person in pybullet, episodes
and the hri command."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from redsdf.control.apf import Controller, Obstacle, RepulsionConfig
from redsdf.experiments.store import read_episodes
from redsdf.model.primitives import BoxField
from redsdf.motion import PickPlaceConfig, PickPlaceGenerator, write_clip
from conftest import assert_close, markdown_rows


@pytest.fixture(scope="module")
def clip_file(tmp_path_factory):
    folder = tmp_path_factory.mktemp("clips")
    return write_clip(PickPlaceGenerator(PickPlaceConfig(duration_s=3.0)).clip(0), folder / "walk.npz")


def test_box_field_is_exact():
    box = BoxField([0.5, 0.0, 0.2], [0.3, 0.2, 0.1])
    x = np.array([[1.0, 0.0, 0.2], [0.5, 0.0, 0.2], [0.5, 0.15, 0.2], [1.0, 0.5, 0.2], [0.5, 0.0, -0.1]])
    distance, gradient = box.distance(x)
    assert_close(distance, [0.2, -0.1, -0.05, np.hypot(0.2, 0.3), 0.2], 1e-6, "distance")
    rng = np.random.default_rng(0)
    points = rng.uniform(-0.5, 1.5, size=(200, 3))
    d, g = box.distance(points)
    step = 1e-3
    for axis in range(3):
        shift = np.zeros(3)
        shift[axis] = step
        numeric = (box.distance(points + shift)[0] - box.distance(points - shift)[0]) / (2 * step)
        smooth = np.abs(numeric - g[:, axis]) < 0.05  # away from the box's medial planes
        assert smooth.mean() > 0.95
    assert_close(np.linalg.norm(g, axis=1), np.ones(len(g)), 1e-5, "unit gradient")



def test_moving_obstacle_is_posed_and_must_be_observed():
    class Kinematics:  # one point at the origin of a 1-dof robot that moves it along x
        joint_names = ("slide",)

        def __call__(self, q):
            position = torch.tensor([[float(q[0]), 0.0, 0.0]], dtype=torch.float64)
            jacobian = torch.tensor([[[1.0], [0.0], [0.0]]], dtype=torch.float64)
            return {"hand": (position, jacobian), "arm": (position, jacobian)}

    person = BoxField([0.0, 0.0, 0.0], [0.1, 0.1, 0.1], "person")
    obstacle = Obstacle("person", person, "arm", repulsion=RepulsionConfig(kappa=0.5, v_bar=1.0), moving=True)
    controller = Controller(Kinematics(), {"h": "hand"}, [obstacle], np.array([-5.0]), np.array([5.0]),
                            np.array([10.0]), dt=0.01)
    pose = np.eye(4)
    pose[:3, 3] = [0.3, 0.0, 0.0]  # the person's box centred 0.3 m ahead: the point is 0.2 m from its face
    step = controller.step(np.zeros(1), {"h": np.zeros(3)}, observed={"person": (np.zeros(0), pose)})
    assert not step.reason
    assert step.min_distance == pytest.approx(0.2, abs=1e-6)
    assert step.qdot[0] < 0  # pushed away, towards -x
    turned = pose.copy()
    turned[:3, :3] = [[0, -1, 0], [1, 0, 0], [0, 0, 1]]  # a turned cube is the same cube: the same distance
    assert controller.step(np.zeros(1), {"h": np.zeros(3)}, observed={"person": (np.zeros(0), turned)}
                           ).min_distance == pytest.approx(0.2, abs=1e-6)
    blind = controller.step(np.zeros(1), {"h": np.zeros(3)})
    assert "not observed" in blind.reason and not blind.qdot.any()


# A scripted scene for known outcomes: one target T for the right hand, 0.26 m from where it starts (0.471,
# -0.667, 0.987), and a person standing still in the zero pose, its thorax's origin (0.223 m above the pelvis)
# at T, so that T lies inside the person's chest; turned to face -y (yaw +pi/2) so that its arms, 0.21 m to
# either side, stand clear of the robot's start. Its hands hang 0.46 m below T, out of reach of the path.
TARGET = (0.62, -0.45, 1.0)
THORAX = np.array([0.0, 0.0, 0.223])  # metres, the default human's body frame at q = 0


def _standing_clip(joints: tuple[str, ...], root: np.ndarray):
    """Two frames of the default human (its ``joints``) in its zero pose at ``root`` (4, 4)."""
    from redsdf.motion.clip import Clip

    return Clip(30.0, joints, np.zeros((2, len(joints))), np.repeat(root[None], 2, axis=0))


def _person_at(position, yaw: float = np.pi / 2) -> np.ndarray:
    """(4, 4) root pose of the default human, turned by ``yaw`` about z, its thorax at ``position`` (metres)."""
    c, s = np.cos(yaw), np.sin(yaw)
    root = np.eye(4)
    root[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    root[:3, 3] = np.asarray(position) - root[:3, :3] @ THORAX
    return root


@pytest.fixture(scope="module")
def human_joints(clip_file) -> tuple[str, ...]:
    from redsdf.motion import read_clip

    return read_clip(clip_file).joint_names


@pytest.fixture(scope="module")
def scripted_clips(tmp_path_factory, human_joints):
    """Episode seed 0 plays a person 3 m away, seed 1 the person around the target (``TARGET``)."""
    folder = tmp_path_factory.mktemp("scripted")
    return [write_clip(_standing_clip(human_joints, _person_at([3.0, 0.0, 1.28])), folder / "away.npz"),
            write_clip(_standing_clip(human_joints, _person_at(TARGET)), folder / "in_the_way.npz")]


@pytest.fixture(scope="module")
def scripted_setup(scripted_clips) -> str:
    """One target, ``TARGET``, per episode of 2 s; the clips of ``scripted_clips``."""
    from redsdf.envs.hri import SharedWorkspaceConfig
    from redsdf.experiments.hri import HriExperimentConfig, _setup

    task = SharedWorkspaceConfig(episode_s=2.0, targets=1, target_boxes=((TARGET, (0.0, 0.0, 0.0)),))
    config = HriExperimentConfig(episodes=2, methods=("none", "hands-cautious", "redsdf-cautious"), task=task)
    return _setup(config, {"files": [str(f) for f in scripted_clips]})


def test_person_in_pybullet_follows_the_clip(clip_file, scripted_setup):
    """Every link of the simulated person sits where the clip's kinematics put it."""
    from redsdf.experiments.hri import _scene
    from redsdf.motion import read_clip

    env = _scene(scripted_setup)[0]  # the scripted episodes' simulation (each episode starts with a reset)
    clip = read_clip(clip_file)
    env.reset(0, clip)
    for _ in range(40):
        env.step(np.zeros(8))
    frame = clip.frame_at(env.time_s)
    expected = clip.root[frame].astype(np.float64) @ env.human_body.link_poses(clip.q[frame].astype(np.float64))[0]
    for k, link in enumerate(env.human_body.link_names):
        assert_close(env.human.link_frame(link), expected[k], 1e-5, link)


def test_an_interpolated_person_moves_every_control_step(clip_file):
    """With ``interpolate_person`` the simulated person sits at the clip resampled to the control rate: a new pose
    every step, halfway between the clip's frames on the steps that held the last frame before."""
    from redsdf.envs.hri import SharedWorkspaceConfig, SharedWorkspaceEnv
    from redsdf.motion import read_clip, resampled

    env = SharedWorkspaceEnv(SharedWorkspaceConfig(episode_s=1.0, interpolate_person=True))
    try:
        clip = read_clip(clip_file)
        env.reset(0, clip)
        fine = resampled(clip, env.config.control_hz)
        wrist = env.human_body.link_names.index("right_hand")
        for step in range(1, 8):
            env.step(np.zeros(8))
            frame = fine.frame_at(env.time_s)
            assert frame == step, "one resampled frame per control step"
            expected = fine.root[frame].astype(np.float64) @ env.human_body.link_poses(
                fine.q[frame].astype(np.float64))[0]
            assert_close(env.human.link_frame("right_hand"), expected[wrist], 1e-5, f"step {step}")
    finally:
        env.close()


def test_scripted_episodes_reach_collide_and_avoid(scripted_setup):
    """The same target with the person away and in the way: without avoidance of the person the hand reaches it in
    the first case and runs into the person's chest in the second; the hands-only baseline, whose spheres never
    come within its reach, moves exactly as no avoidance; ReDSDF keeps the arm off the person for the whole
    episode, and so cannot reach a target inside it. A reached last target is held to the episode's end."""
    from redsdf.experiments.hri import _scene, format_table, run_episode, summarise

    setup = scripted_setup
    task = _scene(setup)[0].config
    steps = task.steps
    reached = run_episode(setup, "none", 0, trace=True)
    assert reached["clip"] == "away" and not reached["collision"], reached["collision_detail"]
    assert reached["targets_reached"] == 1 and reached["success"], "nothing in the way: the hand must reach T"
    errors = np.array(reached["trace"]["hand_error_m"])
    assert len(errors) == reached["steps"] == steps, "the episode runs its whole length after the last target"
    held = task.success_steps
    within = errors < task.success_radius
    first = next(k for k in range(steps) if within[k:k + held].all() and len(within[k:k + held]) == held)
    assert first > 0 and not within[first - 1], "reached on the first run of consecutive steps within the radius"
    assert within[first:].all(), f"then held: {errors[first:].max():.4f} m at most"
    blocked = run_episode(setup, "none", 1)
    assert blocked["clip"] == "in_the_way" and blocked["collision"] and blocked["targets_reached"] == 0
    hit = blocked["collision_detail"]
    assert hit["with"] == "human" and hit["links"][1] == "middle_thorax", hit
    assert hit["time_s"] >= 4 * task.dt, f"the robot starts clear of the person and is driven into it: {hit}"
    hands = run_episode(setup, "hands-cautious", 1)
    same = ("steps", "collision", "collision_detail", "targets_reached", "smoothness")
    assert {k: hands[k] for k in same} == {k: blocked[k] for k in same}, "the hand spheres never push"
    avoided = run_episode(setup, "redsdf-cautious", 1)
    assert not avoided["collision"], avoided["collision_detail"]
    assert avoided["steps"] == steps and avoided["targets_reached"] == 0 and avoided["faults"] == 0
    records = [reached, blocked, hands, avoided]
    table = format_table(summarise(records))
    rows = markdown_rows(table)
    assert table.splitlines()[0] == "| | none | hands-cautious | redsdf-cautious |"
    assert rows["Episodes"] == ["2", "1", "1"]
    assert rows["# collisions (any depth)"] == ["1/2 (1 human)", "1/1 (1 human)", "0/1"]
    # none: targets 1 and 0, mean 0.5 +- 1.96 s / sqrt(2) with s = sqrt(0.5): 0.98
    assert rows["# targets (of 9)"] == ["0.50 ± 0.98", "0.00", "0.00"], "one episode: its value, no interval"
    assert rows["All 9 reached"] == ["50.0 %", "0.0 %", "0.0 %"]


def test_the_person_pushed_by_part_is_avoided_too(scripted_setup):
    """``+parts``: the person's links push each on its own (the table and the robot's body as before); ReDSDF still
    keeps the arm off the person standing in its way, the hand-only spheres push by sphere."""
    from redsdf.experiments.hri import _controller, run_episode

    assert [o.by_part for o in _controller(scripted_setup, "redsdf-cautious+implicit+parts").obstacles] == [
        False, False, True]
    assert _controller(scripted_setup, "hands-cautious+parts").obstacles[2].field.part_names == (
        "left_hand", "right_hand")
    avoided = run_episode(scripted_setup, "redsdf-cautious+implicit+parts", 1)
    assert not avoided["collision"] and avoided["faults"] == 0, avoided["collision_detail"]


def _walking_clip(joints: tuple[str, ...], start, end, seconds: float):
    """The default human in its zero pose facing the robot (-x), its thorax carried in a straight line from
    ``start`` to ``end`` (metres) in ``seconds``, at 30 frames per second."""
    from redsdf.motion.clip import Clip

    frames = int(round(seconds * 30)) + 1
    path = np.linspace(np.asarray(start, dtype=float), np.asarray(end, dtype=float), frames)
    return Clip(30.0, joints, np.zeros((frames, len(joints))), np.stack([_person_at(p, yaw=np.pi) for p in path]))


def test_contacts_tell_a_robot_driven_into_a_person_from_a_person_striking_a_robot_at_rest(
        scripted_setup, tmp_path, human_joints):
    """The scripted episode that drives the hand into a still person's chest is a contact with the robot moving
    towards the person; a person walking at 1 m/s into a robot holding its hand still is one with the robot at
    rest, the person's own speed along the contact normal recorded."""
    from redsdf.envs.hri import SharedWorkspaceConfig
    from redsdf.experiments.hri import HriExperimentConfig, _scene, _setup, format_table, run_episode, summarise

    record = run_episode(scripted_setup, "none", 1)
    assert sum(record["smoothness_terms"].values()) == pytest.approx(record["smoothness"], rel=1e-6, abs=1e-9)
    driven = record["collision_detail"]
    assert driven["with"] == "human" and driven["robot_moving"], driven
    assert driven["robot_speed_mps"] > 0.1 and driven["other_speed_mps"] == 0.0, driven
    env = _scene(scripted_setup)[0]
    env.reset(0, _standing_clip(human_joints, _person_at([3.0, 0.0, 1.28])))
    hand = tuple(env.hand())  # the target is where the hand starts: the PID holds it there
    task = SharedWorkspaceConfig(episode_s=2.0, targets=1, target_boxes=((hand, (0.0, 0.0, 0.0)),),
                                 success_steps=10**6)
    walker = write_clip(_walking_clip(human_joints, (hand[0] + 0.9, hand[1], 1.0), (hand[0] - 0.6, hand[1], 1.0),
                                      1.5), tmp_path / "walker.npz")
    setup = _setup(HriExperimentConfig(episodes=1, methods=("none",), task=task), {"files": [str(walker)]})
    struck = run_episode(setup, "none", 0)
    hit = struck["collision_detail"]
    assert struck["collision"] and hit["with"] == "human" and not hit["robot_moving"], hit
    # the person closes at 1 m/s; along the normal of the piece of the chest the palm meets, 0.14 m/s of it
    assert abs(hit["robot_speed_mps"]) < 0.01 and hit["other_speed_mps"] > 0.1, hit
    rows = markdown_rows(format_table(summarise([run_episode(scripted_setup, "none", 1), struck])))
    assert rows["# contacts, robot moving towards the person"] == ["1"]
    assert rows["# contacts, robot at rest or moving away"] == ["1"]


# The right hand starts 0.20 m from the nearest point of the first target box (0.53 to 0.67, -0.47 to -0.33,
# 0.95 to 1.05 m) and a target is reached after 30 consecutive steps within 3 cm: in 30 steps (0.5 s) the hand
# would have to be within 3 cm after its first, but the PID's 2 m/s cap moves it 3.3 cm a step at most.
SHORT_S = 0.5


def test_hri_command_end_to_end(tmp_path, capsys, scripted_clips, human_joints):
    """Two clips: the person 3 m away (seed 0) and standing where the robot's hand starts (seed 1), where every
    method touches the person on its first step. The table is what the records say."""
    from redsdf.cli import main

    clips = tmp_path / "clips"
    clips.mkdir()
    (clips / "a_away.npz").write_bytes(scripted_clips[0].read_bytes())
    write_clip(_standing_clip(human_joints, _person_at([0.471, -0.667, 0.987])), clips / "b_at_the_hand.npz")
    out = tmp_path / "hri"
    code = main(["hri", "--episodes", "2", "--methods", "none,redsdf-task", "--episode-seconds", str(SHORT_S),
                 "--clips", str(clips), "--out", str(out), "--workers", "1", "--quiet"])
    assert code == 0
    printed = capsys.readouterr().out
    by_key = read_episodes(out)
    assert sorted(by_key) == [("none", 0), ("none", 1), ("redsdf-task", 0), ("redsdf-task", 1)]
    for method in ("none", "redsdf-task"):
        away, touching = by_key[(method, 0)], by_key[(method, 1)]
        assert away["clip"] == "a_away" and not away["collision"] and away["steps"] == 30, away
        assert touching["clip"] == "b_at_the_hand" and touching["steps"] == 1, touching
        assert touching["collision_detail"]["with"] == "human"
        assert away["targets_reached"] == touching["targets_reached"] == 0
    table = (out / "table.md").read_text()
    assert printed.startswith(table), "the command prints the table it wrote"
    rows = markdown_rows(table)
    assert rows["Episodes"] == ["2", "2"] and rows["# collisions (any depth)"] == ["1/2 (1 human)", "1/2 (1 human)"]
    assert rows["# targets (of 9)"] == ["0.00 ± 0.00", "0.00 ± 0.00"] and rows["All 9 reached"] == ["0.0 %", "0.0 %"]
    for k, method in enumerate(("none", "redsdf-task")):
        # smoothness over the collision-free episode alone (seed 0): its value, and no interval of one episode
        assert rows["Smoothness"][k] == f"{by_key[(method, 0)]['smoothness']:.2f}"
    summary = json.loads((out / "summary.json").read_text())["summary"]
    assert summary["none"]["collisions_with"] == {"human": 1, "table": 0, "self": 0}
    csv_rows = (out / "episodes.csv").read_text().splitlines()
    assert len(csv_rows) == 5 and csv_rows[0].split(",")[:5] == ["method", "seed", "clip", "collision",
                                                                 "targets_reached"]
    for name in ("targets.png", "scene_level_set.png", "episode_strip.png"):
        assert (out / name).stat().st_size > 10_000, name
    capsys.readouterr()
    interpolated = main(["hri", "--episodes", "2", "--methods", "none", "--episode-seconds", str(SHORT_S), "--clips",
                         str(clips), "--out", str(out), "--workers", "1", "--quiet", "--interpolate-person"])
    assert interpolated == 2 and "another set-up (task differ" in capsys.readouterr().err, \
        "the person interpolated is another task: its episodes do not join the held ones"
    assert main(["hri", "--episodes", "1", "--methods", "bogus", "--out", str(tmp_path / "bad")]) == 2
    assert main(["hri", "--episodes", "1", "--clips", str(tmp_path / "nothing"), "--out", str(tmp_path / "b")]) == 2


def test_tune_hri_picks_by_all_contacts_or_by_the_persons_alone(tmp_path):
    """``benchmarks/tune_hri.py --picks-only`` runs nothing. Of two settings stronger than the task's, one reaching
    more targets with one palm graze on the table and one reaching fewer untouched, counting every collision picks
    the untouched one as cautious, counting the person's alone (the grid sets only the person's push) the other."""
    def record(method, seed, reached, touched=None):
        detail = None if touched is None else {"with": touched, "robot_moving": True}
        return {"method": method, "seed": seed, "collision": touched is not None, "collision_detail": detail,
                "targets_reached": reached, "success": reached == 9, "smoothness": 1.0, "distance_ms": 1.0,
                "step_ms": 2.0, "faults": 0}

    rows = [record("redsdf:0.1:3.0", s, 8) for s in (100000, 100001)]
    rows += [record("redsdf:0.15:3.0", 100000, 7, touched="table"), record("redsdf:0.15:3.0", 100001, 8)]
    rows += [record("redsdf:0.35:3.0", s, 4) for s in (100000, 100001)]
    (tmp_path / "episodes.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    script = Path(__file__).parents[1] / "benchmarks" / "tune_hri.py"

    def picks(count: str) -> dict:
        done = subprocess.run([sys.executable, str(script), "--out", str(tmp_path), "--episodes", "2", "--picks-only",
                               "--count", count], capture_output=True, text=True, check=True)
        return json.loads(done.stdout[done.stdout.index("\n{") + 1:])

    assert picks("all") == {"redsdf": {"task": "redsdf:0.1:3.0", "cautious": "redsdf:0.35:3.0"}}
    assert picks("person") == {"redsdf": {"task": "redsdf:0.1:3.0", "cautious": "redsdf:0.15:3.0"}}
    empty = subprocess.run([sys.executable, str(script), "--out", str(tmp_path / "none"), "--picks-only"],
                           capture_output=True, text=True)
    assert empty.returncode != 0 and "holds no tuning episodes" in empty.stderr


def test_a_folder_of_generated_clips_grows_where_it_was_moved(tmp_path):
    """A results folder kept in git is grown from another checkout: its set-up names the generated clips by their
    folder in it, not by this machine's path, and the moved folder takes the next seed beside the held one."""
    from redsdf.envs.hri import SharedWorkspaceConfig
    from redsdf.experiments.hri import HriExperimentConfig, run_experiment

    task = SharedWorkspaceConfig(episode_s=SHORT_S)
    run_experiment(HriExperimentConfig(episodes=1, methods=("none",), task=task), tmp_path / "here", workers=1,
                   progress=False)
    setup = json.loads((tmp_path / "here" / "setup.json").read_text())
    assert setup["clips"] == {"generated": "clips"} and "local" not in setup
    held = read_episodes(tmp_path / "here")[("none", 0)]
    (tmp_path / "here").rename(tmp_path / "there")
    records = run_experiment(HriExperimentConfig(episodes=2, methods=("none",), task=task), tmp_path / "there",
                             workers=1, progress=False)
    assert [(r["method"], r["seed"]) for r in records] == [("none", 0), ("none", 1)] and records[0] == held
    assert (tmp_path / "there" / "clips").is_dir()
