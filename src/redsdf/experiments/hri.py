"""The shared-workspace experiment of paper IV-C (Table I, bottom): TIAGo++ reaches 9 targets over a table while a
person across it does pick-and-place; every method on the same seeded targets and motion clips, on local cores
or Ray, resumable, summarised with the paper's metrics.

A method name is ``<distance>-<preset>`` or ``none``:
- ``none``: no avoidance of the person (the table and the robot's own body are still avoided).
- ``hands``: the paper's baseline, the person's two hands as spheres of 7 cm (the authors' radius).
- ``redsdf``: a learned field of the person, posed by the clip every step (``HriExperimentConfig.human_model``).
Every method keeps the right arm's points of interest away from the table by its exact box distance, and from
the robot's body and tucked left arm by the self-collision model, as in whole-body control.
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import asdict, dataclass, field, replace
from functools import lru_cache
from pathlib import Path

import numpy as np

from redsdf.control.apf import Controller, Obstacle, PIDConfig, RepulsionConfig
from redsdf.control.separation import MotionEstimator, SeparationConfig
from redsdf.control.smoothness import Smoothness
from redsdf.control.poi import PointKinematics, PointsOfInterest, on_links
from redsdf.envs.hri import HAND, JOINTS, LEFT_ARM, SharedWorkspaceConfig, SharedWorkspaceEnv
from redsdf.experiments.methods import PERSON_LINKS, CommandShaping, PoIConfig, fallbacks, person_field, split_options
from redsdf.experiments.methods import parse_method as parse_presets
from redsdf.experiments.methods import TASK_PERLINK, resolved_methods
from redsdf.experiments.runner import (LENIENT, LOCAL, CarryOver, check_exempt_pairs, collision_counts,
                                      collision_rows, contact_kinds, contact_record, control_metrics, control_rows,
                                      exempt_pairs, identity, lenient_mean, lenient_outcome, markdown_table, mean_ci,
                                      plus_minus, run_episodes, run_on_depth, step_times)
from redsdf.motion.clip import Clamped, Clip, clamp_to_limits, read_clip, read_clips

DISTANCES = ("hands", "redsdf")
# (kappa m, v_bar m/s) for the person, per distance model and preset. The authors' HRI code used (0.15, 1.5) for
# the person and (0.05, 1.5) for the table (field notes). Chosen by benchmarks/tune_hri.py on 12 episodes from
# seed 100000 (the evaluation uses 0 up) with `choose_presets(score="targets")` under contacts at any depth, whole
# episodes and convex pieces: "task" the setting reaching the most targets, "cautious" the best of the fewest
# collisions with the person among those repelling at least as strongly (the grid sets only the person's push;
# the table's is fixed, and counting its grazes too picks kappa 0.35 m, 4 to 5 of 9 targets); the tables are
# docs/hri_tuning.md. These are the presets of velocity control and the mean over active obstacles (the
# defaults); with position targets and eq. 7's mean (issue 12's table) they were hands (0.25, 1.5) and
# (0.25, 3.0), redsdf (0.25, 1.5) and (0.35, 1.5); before the strict rules, hands task (0.1, 1.5).
PRESETS: dict[str, dict[str, RepulsionConfig]] = {
    "hands": {"task": RepulsionConfig(kappa=0.10, v_bar=3.0), "cautious": RepulsionConfig(kappa=0.15, v_bar=3.0)},
    "redsdf": {"task": RepulsionConfig(kappa=0.10, v_bar=3.0), "cautious": RepulsionConfig(kappa=0.15, v_bar=3.0)},
}
TABLE_REPULSION = RepulsionConfig(kappa=0.05, v_bar=1.5)  # the authors' table field
SELF_REPULSION = TASK_PERLINK  # the per-link self-collision model's whole-body task preset (0.05 m, 2 m/s; the
# cautious one before the whole-body presets were retuned to push at least at the PID's cap)
METHODS = ("none",) + tuple(f"{d}-{p}" for p in ("task", "cautious") for d in DISTANCES)
TABLE_METHODS = ("none", "hands-task", "redsdf-task", "hands-cautious", "redsdf-cautious")  # the paper's order
HAND_RADIUS = 0.07  # metres: the authors' hand spheres
HAND_CENTRE = np.array([0.018, -0.07, 0.0])  # metres, in each hand link's frame: the middle of palm and fingers


def parse_method(method: str) -> tuple[str, RepulsionConfig | None]:
    """(distance model, repulsion of the person) of a method name (``methods.parse_method`` with these presets)."""
    return parse_presets(method, PRESETS)


@dataclass
class HriExperimentConfig:
    """N episodes per method on seeds seed, seed + 1, ... (paper IV-C: 1000 per method)."""

    episodes: int = 1000
    methods: tuple[str, ...] = TABLE_METHODS
    seed: int = 0
    task: SharedWorkspaceConfig = field(default_factory=SharedWorkspaceConfig)
    poi: PoIConfig = field(default_factory=PoIConfig)  # the right arm's points (IV-B: 66 per arm)
    self_model: str = "tiago-self-links"  # body + left arm; the right arm's points query it directly
    human_model: str = PERSON_LINKS  # the person's field for the redsdf methods (any pose within the URDF's limits)
    human_fallback: str = PERSON_LINKS  # answers where a single network d(x, q) as human_model ends its range
    clips: str | None = None  # a folder of the user's clips (episode k plays clip k mod their number), or None:
    # one generated pick-and-place clip per episode, of the episode's seed
    motion: str = "pick-place"  # the generated clips without ``clips``: everyday pick-and-place, or "fast":
    # faster and sudden whole-body motion (``motion.pick_place.fast_motion``)
    separation: SeparationConfig = field(default_factory=SeparationConfig)  # of the "+speed" methods
    threads: int = 1  # torch threads per worker; timings are reported for this many
    combine: str = "active"  # a point's pushes over its obstacles: the mean over those within their kappa (the
    # table and the body then do not dilute the person's push, nor it theirs), "mean" over all (eq. 7), or "faded":
    # the active mean with weights that fade out towards kappa, so that it does not jump (Controller)
    profile: str = "linear"  # every push's speed over distance: eq. 6's, or "smooth", continuous in its slope at
    # kappa (RepulsionConfig.profile)
    max_acceleration: float | None = None  # rad/s^2 (m/s^2 for the torso) per joint: the command's change per
    # step bounded (Controller); None: unbounded, as the paper
    max_jerk: float | None = None  # rad/s^3 per joint, the same for the change of the change

    def __post_init__(self) -> None:
        CommandShaping(self.combine, self.profile, self.max_acceleration, self.max_jerk)  # checks them
        from redsdf.motion.pick_place import MOTIONS

        if self.motion not in MOTIONS:
            raise ValueError(f"unknown motion '{self.motion}'; motions are {', '.join(MOTIONS)}")
        if isinstance(self.separation, dict):  # as read back from a set-up
            self.separation = SeparationConfig(**self.separation)
        if self.episodes < 1:
            raise ValueError(f"need at least one episode, got {self.episodes}")
        for method in self.methods:
            parse_method(method)

    def to_dict(self) -> dict:
        return json.loads(json.dumps(asdict(self)))


class SharedWorkspaceControllers:
    """Builds the controller of any method, sharing the robot's points and the loaded models."""

    def __init__(self, env: SharedWorkspaceEnv, poi: PoIConfig, self_model: str, human_model: str,
                 pid: PIDConfig | None = None, shaping: CommandShaping | None = None,
                 human_fallback: str = PERSON_LINKS, separation: SeparationConfig | None = None):
        self.env, self.self_model, self.human_model, self.pid = env, self_model, human_model, pid
        self.shaping = shaping or CommandShaping(combine="active")
        self.human_fallback, self.separation = human_fallback, separation or SeparationConfig()
        body = env.body
        chain = body.chain.restricted(list(body.link_names), JOINTS)
        self.lower, self.upper, self.max_speed = chain.lower, chain.upper, chain.velocity
        link, offset = body.frame_offset(f"hand_{HAND}_grasping_frame")
        self.points = {"hand": PointsOfInterest((link,), offset[None]),
                       "arm": on_links(body, tuple(p.format(side=HAND) for p in poi.links), poi.per_arm,
                                       seed=poi.seed)}
        self.kinematics = PointKinematics(body.chain, JOINTS, self.points)
        self._fixed = self._fixed_obstacles()
        self._human: dict[str, object] = {}

    def _fixed_obstacles(self) -> list[Obstacle]:
        import redsdf
        from redsdf.model.primitives import BoxField

        c = self.env.config
        model = redsdf.load(self.self_model)
        wanted = ("torso_lift_joint",) + LEFT_ARM
        if tuple(model.joint_names) != wanted:
            raise ValueError(f"model '{self.self_model}' is not a TIAGo++ self-collision model (body + left arm): "
                             f"its joints are {', '.join(model.joint_names)}")
        held = dict(zip(LEFT_ARM, c.tucked_left))
        return [Obstacle("body + left arm", model, "arm", wanted, held=held, repulsion=self._shaped(SELF_REPULSION)),
                Obstacle("table", BoxField(c.table_centre, c.table_half_extents, "table"), "arm",
                         repulsion=self._shaped(TABLE_REPULSION))]

    def _shaped(self, repulsion: RepulsionConfig | None) -> RepulsionConfig | None:
        return None if repulsion is None else replace(repulsion, profile=self.shaping.profile)

    def human_field(self, distance: str):
        """The person's field of a distance model (loaded once); a single network comes with its per-link fallback
        (``methods.person_field``)."""
        if distance not in self._human:
            if distance == "redsdf":
                from redsdf.model.scaled import for_body

                # the model is of the default human: posed for the person's size (envs.hri human_height)
                self._human[distance] = for_body(person_field(self.human_model, self.human_fallback),
                                                 self.env.human_body)
            else:
                from redsdf.model.spheres import SphereField

                person, hands = self.env.human_body, ["left_hand", "right_hand"]
                self._human[distance] = SphereField(person, hands, person.placed(hands, np.stack([HAND_CENTRE] * 2)),
                                                    np.full(2, HAND_RADIUS) * person.link_ratio["right_hand"])
        return self._human[distance]

    def fallbacks(self) -> int:
        """Queries the person's fields have so far answered by their per-link fallback (``WithFallback``)."""
        return sum(fallbacks(field) for field in self._human.values())

    def controller(self, method: str) -> Controller:
        distance, repulsion = parse_method(method)
        repulsion = self._shaped(repulsion)
        options = split_options(method)[1]
        obstacles = list(self._fixed)
        if distance != "none":
            obstacles.append(Obstacle("human", self.human_field(distance), "arm", repulsion=repulsion, moving=True,
                                      conservative="margin" in options, by_part="parts" in options,
                                      separation=self.separation if "speed" in options else None))
        elif options - {"implicit", "antiwindup"}:
            raise ValueError(f"'{method}': no avoidance of the person takes no options but +implicit and +antiwindup")
        return Controller(self.kinematics, {HAND: "hand"}, obstacles, self.lower, self.upper, self.max_speed,
                          repulsion=repulsion or self._shaped(PRESETS["redsdf"]["task"]), pid=self.pid,
                          dt=self.env.config.dt, combine=self.shaping.combine,
                          max_acceleration=self.shaping.max_acceleration, max_jerk=self.shaping.max_jerk,
                          implicit="implicit" in options, hold_integral="antiwindup" in options)


@lru_cache(maxsize=2)
def _scene(setup: str) -> tuple[SharedWorkspaceEnv, SharedWorkspaceControllers]:
    """The simulation and controller builder of a worker process, made once per set-up (a JSON string)."""
    import torch

    values = json.loads(setup)
    torch.set_num_threads(values["threads"])
    env = SharedWorkspaceEnv(SharedWorkspaceConfig(**values["task"]))
    check_exempt_pairs(env, values["exempt_pairs"])
    shaping = CommandShaping(values["combine"], values["profile"], values["max_acceleration"], values["max_jerk"])
    return env, SharedWorkspaceControllers(env, PoIConfig(**values["poi"]), values["self_model"],
                                           values["human_model"], shaping=shaping,
                                           human_fallback=values["human_fallback"],
                                           separation=SeparationConfig(**values["separation"]))


@lru_cache(maxsize=16)
def _controller(setup: str, method: str) -> Controller:
    return _scene(setup)[1].controller(method)


def _setup(config: HriExperimentConfig, clips: dict) -> str:
    """The set-up every episode of an experiment shares, as a JSON string: the task, the points, the models and
    where the clips come from (``prepare_clips``; generated ones by their folder's name in the experiment folder,
    its path on this machine under ``runner.LOCAL``), the code's and the models' identity (``runner.identity``),
    but not the methods or the number of episodes, so a run can grow."""
    values = config.to_dict()
    kept = {k: values[k] for k in ("task", "poi", "self_model", "human_model", "human_fallback", "threads", "seed",
                                   "combine", "separation", "profile", "max_acceleration", "max_jerk")}
    models = {"self": config.self_model, "human": config.human_model, "fallback": config.human_fallback or ""}
    local = {}
    if "generated" in clips:  # kept by their folder's name in the experiment folder, which may move
        local["clips"] = clips["generated"]
        clips = {**clips, "generated": Path(clips["generated"]).name}
    return json.dumps({**kept, "clips": clips, "exempt_pairs": exempt_pairs(SharedWorkspaceEnv, config.task),
                       "identity": identity(models), LOCAL: local}, sort_keys=True)


def episode_clip(setup: str, seed: int) -> tuple[str, Clip, Clamped]:
    """The clip file name and clip an episode of ``seed`` plays: its own generated clip, or the user's clip
    number (seed - first seed) mod their count; clamped into the person's joint limits as it is read (with a
    ``ClipClampedWarning``), and what that moved."""
    values = json.loads(setup)
    clips = values["clips"]
    if "files" in clips:
        path = Path(clips["files"][(seed - values["seed"]) % len(clips["files"])])
    else:
        from redsdf.motion.pick_place import clip_file

        path = clip_file(values[LOCAL]["clips"], seed, clips.get("motion", "pick-place"))
    human = _scene(setup)[0].human_body
    clip, clamped = clamp_to_limits(read_clip(path).for_body(human.joint_names), human.limits, path.stem)
    return path.stem, clip, clamped


def run_episode(setup: str, method: str, seed: int, trace: bool = False, observer=None) -> dict:
    """One episode of ``method`` on the targets and clip of ``seed``; pure in its arguments but for timings.
    ``observer(step, env, q)``, if given, is called after every step (pictures)."""
    env, controllers = _scene(setup)
    controller = _controller(setup, method)
    c = env.config
    clip_name, clip, clamped = episode_clip(setup, seed)
    q, targets, human = env.reset(seed, clip)
    controller.reset()
    motion = MotionEstimator()  # the person's joint and root velocities, from the replayed frames
    active, held, steps, collision, faults, fallback_steps, slowed = 0, 0, 0, None, [], 0, 0
    strict, deep_collision = None, None
    deepest_allowed = run_on_depth(c)  # episodes run on past shallower contacts: both rules' counts
    smoothness = Smoothness(c.control_hz)
    distance_ms, step_ms, nearest, errors, events, gains = [], [], [], [], [], []
    watch = _Events(controller, controllers.points["arm"].links)

    def outcome(contact: dict | None) -> dict:
        """What the episode's rule-dependent metrics are if it ends now, in ``contact`` (None: no contact)."""
        return {"steps": steps, "collision": contact is not None, "collision_detail": contact,
                "targets_reached": active, "success": active == len(targets),
                **dict(zip(("smoothness", "smoothness_terms"), smoothness.per_step()))}  # over the steps run

    for step in range(c.steps):
        answered_before = controllers.fallbacks()
        observed = (*human, motion.update(*human, env.person.stamp_s))
        goal = targets[min(active, len(targets) - 1)]  # after the last, the robot holds it as the person goes on
        command = controller.step(q, {HAND: goal}, observed={"human": observed})
        if command.reason:
            faults.append(command.reason)
        slowed += command.speed_scale < 1
        fallback_steps += controllers.fallbacks() > answered_before
        result = env.step(command.qdot)
        q, human, steps = result.q, result.human, step + 1
        if observer is not None:
            observer(steps, env, q)
        distance_ms.append(command.distance_ms)
        step_ms.append(command.step_ms)
        smoothness.add(command.qdot, command.parts, command.scale, command.residual)  # the authors' measure
        error = float(np.linalg.norm(result.hand - goal))
        if trace:
            errors.append(error)
            nearest.append(command.min_distance)
            gains.append(round(command.stiffness, 4))
            events.extend((step * c.dt, what) for what in watch(command))
        hit = result.collision
        if hit is not None and collision is None:  # the strict rule's end: the outcome as it stands now
            collision = contact_record(*hit, steps * c.dt)
            strict = outcome(collision)
        deep = result.deeper_than(deepest_allowed)
        if deep is not None:  # the 1 mm rule's end
            deep_collision = contact_record(*deep, steps * c.dt)
            break
        held = held + 1 if error < c.success_radius and active < len(targets) else 0
        if held >= c.success_steps:
            active, held = active + 1, 0
            if active < len(targets):
                controller.reset(pids_only=True)  # a new target: the PID starts afresh
                events.append((steps * c.dt, "target switch"))
    record = {
        "method": method, "seed": seed, "clip": clip_name, **(strict or outcome(deep_collision)),
        LENIENT: lenient_outcome(outcome(deep_collision)),  # as it ran on
        **step_times(distance_ms, step_ms), "faults": len(faults), "first_fault": faults[0] if faults else "",
        "fallbacks": fallback_steps, "clip_clamped": clamped.values, "slowed_steps": slowed,
    }
    if trace:
        record["trace"] = {"hand_error_m": errors, "nearest_m": nearest, "dt": c.dt, "push_gain": gains,
                           "squared_acceleration": [round(v, 3) for _, v in smoothness.jumps],
                           "events": [[round(t, 4), what] for t, what in events]}
    return record


class _Events:
    """What may make a command jump, step by step: an obstacle crossing its kappa (in or out) and the point of
    interest nearest an obstacle moving to another link."""

    def __init__(self, controller: Controller, point_links: tuple[str, ...]):
        self.kappa = {o.name: (o.repulsion or controller.repulsion).kappa for o in controller.obstacles}
        self.point_links = point_links
        self._inside: dict[str, bool] = {}
        self._link: dict[str, str] = {}

    def __call__(self, command) -> list[str]:
        found = []
        for name, distance in command.nearest.items():
            inside = distance < self.kappa[name]
            if name in self._inside and inside != self._inside[name]:
                found.append(f"{name} {'within' if inside else 'beyond'} kappa")
            self._inside[name] = inside
            index = command.nearest_point.get(name, -1)
            link = self.point_links[index] if 0 <= index < len(self.point_links) else ""
            if inside and self._link.get(name, link) != link:
                found.append(f"{name}: nearest link {link}")
            self._link[name] = link
        return found


def prepare_clips(config: HriExperimentConfig, out: Path, workers: int, progress: bool) -> dict:
    """Where the episodes' clips come from: the user's files (``config.clips``, {"files": [...]}), or one
    generated per episode seed in out/clips ({"generated": folder}; made once, kept), made for the person's
    height (``SharedWorkspaceConfig.human_height``: out/clips-1.600m for 1.6 m)."""
    if config.clips:
        return {"files": [str((Path(config.clips) / f"{name}.npz").resolve()) for name, _ in read_clips(config.clips)]}
    from redsdf.motion.pick_place import motion_config, write_clips

    seeds = list(range(config.seed, config.seed + config.episodes))
    height = config.task.human_height
    folder = out / ("clips" + ("" if config.motion == "pick-place" else f"-{config.motion}") +
                    ("" if height is None else f"-{height:.3f}m"))
    write_clips(folder, seeds, motion_config(config.motion, config.task.episode_s + 2.0), workers=workers,
                progress=progress, motion=config.motion, height=height)
    generated = {"generated": str(folder.resolve())}
    return generated if config.motion == "pick-place" else {**generated, "motion": config.motion}


def run_experiment(config: HriExperimentConfig, out: str | os.PathLike, workers: int | None = None,
                   ray_address: str | None = None, progress: bool = True,
                   carry_over: int | CarryOver = 0) -> list[dict]:
    """Run (or finish) the experiment in ``out``: every method on ``config.episodes`` seeds (``run_episodes``;
    ``carry_over``: seeds replayed before this code continues a folder of other code)."""
    out = Path(out)
    workers = workers or os.cpu_count() or 1
    setup = _setup(config, prepare_clips(config, out, workers, progress))
    seeds = list(range(config.seed, config.seed + config.episodes))
    return run_episodes(run_episode, setup, config.methods, seeds, out, workers, ray_address, progress,
                        definitions=resolved_methods(config.methods, parse_method), carry_over=carry_over)


def summarise(records: list[dict]) -> dict[str, dict]:
    """Table I (bottom) per method: collisions, targets reached (mean, 95 % interval), smoothness over
    collision-free episodes, and median distance and control-step times; with what the robot collided."""
    summary = {}
    for method in dict.fromkeys(r["method"] for r in records):
        mine = [r for r in records if r["method"] == method]
        hits = [r["collision_detail"]["with"] for r in mine if r["collision"]]
        summary[method] = {
            "episodes": len(mine), **collision_counts(mine),
            "collisions_with": {what: hits.count(what) for what in ("human", "table", "self")},
            "human_contacts": contact_kinds([r["collision_detail"] for r in mine]),
            "targets": mean_ci([r["targets_reached"] for r in mine]),
            "targets_lenient": lenient_mean(mine, "targets_reached"),
            "all_targets": float(np.mean([r["success"] for r in mine])),
            **control_metrics(mine),
            "fallbacks": int(sum(r.get("fallbacks", 0) for r in mine)),  # episodes run before it was counted: 0
            "clip_clamped": int(sum(r.get("clip_clamped", 0) for r in mine)),
            "slowed_steps": int(sum(r.get("slowed_steps", 0) for r in mine)),
            "smoothness_terms": smoothness_terms(mine),
        }
    return summary


def smoothness_terms(records: list[dict]) -> dict[str, float]:
    """The smoothness split (``control.smoothness``) averaged over the collision-free episodes that kept it, the
    terms' names shortened: they add up to the mean smoothness of those episodes."""
    kept = [r["smoothness_terms"] for r in records if not r["collision"] and "smoothness_terms" in r]
    names = {"body + left arm": "body", "rescaling to the limits": "rescaling",
             "joints at a limit and the rate bound": "rest"}
    terms = dict.fromkeys(k for t in kept for k in t)
    return {names.get(k, k): float(np.mean([t.get(k, 0.0) for t in kept])) for k in terms}


def format_table(summary: dict[str, dict], threads: int = 1) -> str:
    """A markdown table laid out like the paper's Table I, bottom (methods as columns)."""
    def hits(s: dict) -> str:
        parts = [f"{n} {w}" for w, n in s["collisions_with"].items() if n]
        return f"{s['collisions']}/{s['episodes']}" + (f" ({', '.join(parts)})" if parts else "")

    return markdown_table(summary, [("Episodes", lambda s: str(s["episodes"])), ("# collisions (any depth)", hits),
                                    collision_rows()[1],
                                    ("# contacts, robot moving towards the person",
                                     lambda s: str(s.get("human_contacts", {}).get("robot_moving", "-"))),
                                    ("# contacts, robot at rest or moving away",
                                     lambda s: str(s.get("human_contacts", {}).get("robot_still", "-"))),
                                    ("# targets (of 9)", lambda s: plus_minus(s["targets"])),
                                    ("# targets, 1 mm rule", lambda s: "-" if s.get("targets_lenient") is None
                                     else plus_minus(s["targets_lenient"])),
                                    ("All 9 reached", lambda s: f"{100 * s['all_targets']:.1f} %"),
                                    *control_rows(threads),
                                    ("Per-link fallbacks (steps)", lambda s: str(s.get("fallbacks", 0))),
                                    ("Attraction slowed by the separation (steps)",
                                     lambda s: str(s.get("slowed_steps", 0))),
                                    ("Smoothness by term", lambda s: ", ".join(
                                        f"{k} {v:.0f}" for k, v in s.get("smoothness_terms", {}).items()))])


def traced_episode(config: HriExperimentConfig, out: Path, method: str, seed: int, frames: int = 0,
                   every_s: float = 2.5) -> tuple[dict, list]:
    """One episode in this process with its trace and, with ``frames``, pictures every ``every_s`` seconds:
    (time s, RGB image, the arm's points of interest in pixels), the 9 targets drawn as green balls."""
    from redsdf.envs.bullet import project

    setup = _setup(config, prepare_clips(config, out, 1, False))
    env, controllers = _scene(setup)
    every = max(1, int(round(every_s * env.config.control_hz)))
    pictures = []

    markers = []

    def observe(step: int, env: SharedWorkspaceEnv, q: np.ndarray) -> None:
        if not markers:
            markers.extend(env.robot.add_marker(t, radius=0.015) for t in env.targets)
        if frames and (step == 1 or step % every == 0) and len(pictures) < frames:
            image, camera = env.robot.render(**SCENE_CAMERA)
            pixels, _ = project(camera, controllers.kinematics(q)["arm"][0].numpy())
            pictures.append((step * env.config.dt, image, pixels))

    start = time.perf_counter()
    try:
        record = run_episode(setup, method, seed, trace=True, observer=observe)
    finally:
        for marker in markers:
            env.robot.p.removeBody(marker, physicsClientId=env.robot.client)
    record["wall_s"] = time.perf_counter() - start
    return record, pictures


SCENE_CAMERA = {"eye": (0.35, -2.1, 1.85), "look_at": (0.85, -0.15, 0.85), "fov": 50.0}


def run_and_report(config: HriExperimentConfig, out: str | os.PathLike, workers: int | None = None,
                   ray_address: str | None = None, progress: bool = True, pictures: bool = True,
                   carry_over: int | CarryOver = 0) -> str:
    """The experiment and what it leaves in ``out``: the episodes (``experiments.store``) and their .csv,
    summary.json, table.md and, with ``pictures``, the targets reached per method, the person's 10 cm level set in
    the scene (paper Fig. 3b) and a strip of the first ReDSDF episode. Returns the table."""
    from redsdf.experiments import report

    out = Path(out)
    records = run_experiment(config, out, workers=workers, ray_address=ray_address, progress=progress,
                             carry_over=carry_over)
    summary = summarise(records)
    table = format_table(summary, threads=config.threads)
    report.write_csv(records, out / "episodes.csv", columns=CSV_COLUMNS)
    report.write_summary(summary, table, out, config.to_dict())
    if pictures:
        report.plot_counts(records, "targets_reached", "targets reached (of 9)", out / "targets.png")
        traced = {r["method"]: r for r in records if r["seed"] == config.seed and "trace" in r}
        if traced:
            report.plot_nearest_distance(traced, out / "nearest_distance.png")
            report.plot_command_jumps(traced, out / "command_jumps.png")
        scene_picture(config, out, out / "scene_level_set.png")
        shown = next((m for m in config.methods if m.startswith("redsdf")), config.methods[0])
        _, frames = traced_episode(config, out, shown, config.seed, frames=6)
        report.episode_strip(frames, out / "episode_strip.png", f"{shown}, seed {config.seed}")
    return table


CSV_COLUMNS = ("method", "seed", "clip", "collision", "targets_reached", "success", "smoothness", "steps",
               "distance_ms", "step_ms", "faults", "fallbacks", "clip_clamped", "slowed_steps")


def scene_picture(config: HriExperimentConfig, out: Path, path: Path, time_s: float = 6.0,
                  level: float = 0.10) -> None:
    """The scene at ``time_s`` of the first episode's clip with the ``level`` set of the person's field as a red
    point cloud (paper Fig. 3b)."""
    from redsdf.envs.bullet import project
    from redsdf.experiments import report
    from redsdf.evaluation.level_sets import level_set_points

    setup = _setup(config, prepare_clips(config, out, 1, False))
    env, controllers = _scene(setup)
    _, clip, _ = episode_clip(setup, config.seed)
    env.reset(config.seed, clip)
    q_human, root = env.pose_human(time_s)
    field = controllers.human_field("redsdf")
    radius = float(getattr(field, "radius", None) or field.metadata["body"]["radius"])
    local = level_set_points(field, field.centre, radius, q_human, level=level, count=12000)
    world = local @ root[:3, :3].T + root[:3, 3]
    image, camera = env.robot.render(**SCENE_CAMERA)
    pixels, _ = project(camera, world)
    report.episode_strip([(time_s, image, pixels)], path, f"the person's {100 * level:.0f} cm level set "
                         f"({config.human_model})", colour="tab:red", size=1)
