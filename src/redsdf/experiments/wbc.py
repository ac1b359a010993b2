"""The whole-body control experiment of paper IV-B (Table I, top): episodes of every method on the same seeded
targets, run on local cores or Ray, resumable, and summarised with the paper's metrics."""

from __future__ import annotations

import json
import os
import time
from dataclasses import asdict, dataclass, field
from functools import lru_cache
from pathlib import Path

import numpy as np

from redsdf.control.smoothness import Smoothness
from redsdf.envs.wbc import HANDS, WholeBodyEnv, WholeBodyTaskConfig
from redsdf.experiments.methods import (TABLE_METHODS, CommandShaping, PoIConfig, WholeBodyControllers, parse_method,
                                       resolved_methods)
from redsdf.experiments.runner import (LENIENT, CarryOver, check_exempt_pairs, collision_counts,
                                      collision_rows, contact_record, control_metrics, control_rows, exempt_pairs,
                                      identity, lenient_mean, lenient_outcome, markdown_table, mean_ci, plus_minus,
                                      run_episodes, run_on_depth, step_times)


@dataclass
class WholeBodyExperimentConfig:
    """N episodes per method on seeds seed, seed + 1, ... (paper IV-B: 1000 per method)."""

    episodes: int = 1000
    methods: tuple[str, ...] = TABLE_METHODS
    seed: int = 0  # the evaluation seeds; presets were tuned on seeds from 100000 up
    task: WholeBodyTaskConfig = field(default_factory=WholeBodyTaskConfig)
    poi: PoIConfig = field(default_factory=PoIConfig)
    model: str = "tiago-self"  # the self-collision model of the redsdf methods: one network d(x, q)
    links_model: str = "tiago-self-links"  # the per-link self-collision model of the perlink methods
    threads: int = 1  # torch threads per worker; timings are reported for this many
    combine: str = "mean"  # a point's pushes over its obstacles: eq. 7's mean, "active" (the mean over those within
    # kappa) or "faded" (weights fading out towards kappa: no jump); Controller
    profile: str = "linear"  # eq. 6's push over distance, or "smooth" (continuous slope at kappa)
    max_acceleration: float | None = None  # rad/s^2 (m/s^2 for the torso) per joint, None: unbounded (the paper)
    max_jerk: float | None = None  # rad/s^3 per joint

    def __post_init__(self) -> None:
        CommandShaping(self.combine, self.profile, self.max_acceleration, self.max_jerk)  # checks them
        if self.episodes < 1:
            raise ValueError(f"need at least one episode, got {self.episodes}")
        for method in self.methods:
            parse_method(method)

    def to_dict(self) -> dict:
        return json.loads(json.dumps(asdict(self)))


@lru_cache(maxsize=2)
def _scene(setup: str) -> tuple[WholeBodyEnv, WholeBodyControllers]:
    """The simulation and the controller builder of a worker process, made once per set-up (a JSON string)."""
    import torch

    values = json.loads(setup)
    torch.set_num_threads(values["threads"])
    env = WholeBodyEnv(WholeBodyTaskConfig(**values["task"]))
    check_exempt_pairs(env, values["exempt_pairs"])
    shaping = CommandShaping(values["combine"], values["profile"], values["max_acceleration"], values["max_jerk"])
    return env, WholeBodyControllers(env.body, env.config.dt, PoIConfig(**values["poi"]), model=values["model"],
                                     links_model=values["links_model"], start=env.start_body_q, shaping=shaping)


@lru_cache(maxsize=16)
def _controller(setup: str, method: str):
    return _scene(setup)[1].controller(method)


def _setup(config: WholeBodyExperimentConfig) -> str:
    """What every episode shares, as a JSON string: the task, the points, the models (and their weights' hashes),
    the link pairs whose contacts do not count, the threads and the code's version; not the methods or the number
    of episodes, so that a run can grow."""
    values = config.to_dict()
    kept = {k: values[k] for k in ("task", "poi", "model", "links_model", "threads", "combine", "profile",
                                   "max_acceleration", "max_jerk")}
    models = {role: name if isinstance(name, str) else "" for role, name in
              (("model", config.model), ("links_model", config.links_model))}
    return json.dumps({**kept, "exempt_pairs": exempt_pairs(WholeBodyEnv, config.task), "identity": identity(models)},
                      sort_keys=True)


def run_episode(setup: str, method: str, seed: int, trace: bool = False, observer=None) -> dict:
    """One episode of ``method`` on the targets of ``seed``; a pure function of its arguments (but for timings).
    ``observer(step, env, q)``, if given, is called after every step (pictures).

    Returns a JSON-able record: the paper's metrics for this episode, and with ``trace`` the per-step hand errors
    (m), nearest distance read by the controller (m) and commanded joint speeds.
    """
    env, _ = _scene(setup)
    controller = _controller(setup, method)
    c = env.config
    q, targets = env.reset(seed)
    controller.reset()
    hands = env.hands()
    held, still, reach_step, collision, deep_collision, strict, faults = 0, 0, None, None, None, None, []
    deepest_allowed = run_on_depth(c)  # episodes run on past shallower contacts: both rules' counts
    smoothness, steps = Smoothness(c.control_hz), 0
    distance_ms, step_ms, nearest, errors, speeds, gains = [], [], [], [], [], []

    def outcome(contact: dict | None) -> dict:
        """What the episode's rule-dependent metrics are if it ends now, in ``contact`` (None: no contact)."""
        final = {side: float(np.linalg.norm(hands[side] - targets[side])) for side in HANDS}
        return {"steps": steps, "collision": contact is not None, "collision_detail": contact,
                "success": contact is None and max(final.values()) < c.success_radius,
                "final_error_m": float(np.mean(list(final.values()))), "final_error_per_hand_m": final,
                "reach_time_s": (reach_step * c.dt) if reach_step is not None else c.episode_s,
                # mean over the full episode's steps: a settled tail adds nothing, as it would if it were run
                **dict(zip(("smoothness", "smoothness_terms"), smoothness.per_step(c.steps - 1)))}

    for step in range(c.steps):
        command = controller.step(q, targets)
        if command.reason:
            faults.append(command.reason)
        result = env.step(command.qdot)
        q, hands, steps = result.q, result.hands, step + 1
        if observer is not None:
            observer(steps, env, q)
        error = {side: float(np.linalg.norm(hands[side] - targets[side])) for side in HANDS}
        distance_ms.append(command.distance_ms)
        step_ms.append(command.step_ms)
        smoothness.add(command.qdot, command.parts, command.scale, command.residual)  # the authors' measure
        if trace:
            errors.append([error[s] for s in HANDS])
            nearest.append(command.min_distance)
            gains.append(round(command.stiffness, 4))
            speeds.append(float(np.abs(command.qdot).max()))
        if result.contacts and collision is None:  # the strict rule's end: the outcome as it stands now
            collision = contact_record("self", result.contacts[0], steps * c.dt)
            strict = outcome(collision)
        deep = [contact for contact in result.contacts if contact.depth > deepest_allowed]
        if deep:  # the 1 mm rule's end
            deep_collision = contact_record("self", deep[0], steps * c.dt)
            break
        held = held + 1 if max(error.values()) < c.success_radius else 0
        if held > c.success_steps and reach_step is None:
            reach_step = steps
        still = still + 1 if held and np.abs(command.qdot).max() < c.settle_speed else 0
        if c.settle_s and still >= c.settle_s * c.control_hz:
            break  # settled: the rest of the episode would repeat this still state
    record = {"method": method, "seed": seed, **(strict or outcome(deep_collision)),
              **step_times(distance_ms, step_ms), "faults": len(faults), "first_fault": faults[0] if faults else "",
              "targets": {side: targets[side].tolist() for side in HANDS}}
    record[LENIENT] = lenient_outcome(outcome(deep_collision))  # as it ran on
    if trace:
        record["trace"] = {"hand_error_m": errors, "nearest_m": nearest, "max_speed": speeds, "dt": c.dt,
                           "push_gain": gains}
    return record


def run_experiment(config: WholeBodyExperimentConfig, out: str | os.PathLike, workers: int | None = None,
                   ray_address: str | None = None, progress: bool = True,
                   carry_over: int | CarryOver = 0) -> list[dict]:
    """Run (or finish) the experiment in ``out``: every method on ``config.episodes`` seeds (``run_episodes``;
    ``carry_over``: seeds replayed before this code continues a folder of other code). Returns the records of all
    episodes, in (seed, method) order."""
    seeds = list(range(config.seed, config.seed + config.episodes))
    return run_episodes(run_episode, _setup(config), config.methods, seeds, out, workers, ray_address, progress,
                        definitions=resolved_methods(config.methods, parse_method), carry_over=carry_over)


def summarise(records: list[dict]) -> dict[str, dict]:
    """The paper's metrics per method (IV-B): success rate, collisions, final error, reach time, smoothness over
    collision-free episodes, and median distance and control-step times."""
    summary = {}
    for method in dict.fromkeys(r["method"] for r in records):
        mine = [r for r in records if r["method"] == method]
        summary[method] = {
            "episodes": len(mine), "success_rate": float(np.mean([r["success"] for r in mine])),
            "success_rate_lenient": lenient_mean(mine, "success"), **collision_counts(mine),
            "final_error_cm": mean_ci([100 * r["final_error_m"] for r in mine]),
            "reach_time_s": mean_ci([r["reach_time_s"] for r in mine]),
            **control_metrics(mine),
        }
    return summary


def format_table(summary: dict[str, dict], threads: int = 1) -> str:
    """A markdown table laid out like the paper's Table I (methods as columns)."""
    return markdown_table(summary, [("Episodes", lambda s: str(s["episodes"])),
                                    ("Success rate", lambda s: f"{100 * s['success_rate']:.1f} %"),
                                    *collision_rows(),
                                    ("Success rate, 1 mm rule", lambda s: "-" if s["success_rate_lenient"] is None
                                     else f"{100 * s['success_rate_lenient'][0]:.1f} %"),
                                    ("Final err. (cm)", lambda s: plus_minus(s["final_error_cm"])),
                                    ("Reach time (s)", lambda s: plus_minus(s["reach_time_s"])),
                                    *control_rows(threads)])


def traced_episode(config: WholeBodyExperimentConfig, method: str, seed: int, frames: int = 0) -> tuple[dict, list]:
    """One episode in this process with its per-step trace and, with ``frames``, that many pictures spread over
    its first 12 s: (time s, RGB image, points of interest in pixels) each, the targets drawn as green balls."""
    from redsdf.envs.bullet import project
    from redsdf.experiments.methods import arm_points_world

    setup = _setup(config)
    env, controllers = _scene(setup)
    every = max(1, int(12 * env.config.control_hz) // max(frames, 1))
    pictures, markers = [], []

    def observe(step: int, env: WholeBodyEnv, q: np.ndarray) -> None:
        if not markers:
            markers.extend(env.robot.add_marker(t) for t in env.targets.values())
        if frames and (step == 1 or step % every == 0) and len(pictures) < frames:
            image, camera = env.robot.render()
            pixels, _ = project(camera, arm_points_world(controllers, q))
            pictures.append((step * env.config.dt, image, pixels))

    start = time.perf_counter()
    try:
        record = run_episode(setup, method, seed, trace=True, observer=observe)
    finally:
        for marker in markers:
            env.robot.p.removeBody(marker, physicsClientId=env.robot.client)
    record["wall_s"] = time.perf_counter() - start
    return record, pictures


def run_and_report(config: WholeBodyExperimentConfig, out: str | os.PathLike, workers: int | None = None,
                   ray_address: str | None = None, progress: bool = True, pictures: bool = True,
                   carry_over: int | CarryOver = 0) -> str:
    """The experiment and everything it leaves in ``out``: the episodes (``experiments.store``) and their .csv,
    summary.json, table.md and, with ``pictures``, the distributions, the nearest distance over one episode per
    method and a strip of the first ReDSDF episode. Returns the table."""
    from redsdf.experiments import report

    out = Path(out)
    records = run_experiment(config, out, workers=workers, ray_address=ray_address, progress=progress,
                             carry_over=carry_over)
    summary = summarise(records)
    table = format_table(summary, threads=config.threads)
    report.write_csv(records, out / "episodes.csv")
    report.write_summary(summary, table, out, config.to_dict())
    if pictures:
        report.plot_distributions(records, out / "distributions.png")
        traced = {r["method"]: r for r in records if r["seed"] == config.seed and r["method"] != "none"}
        if traced:
            report.plot_nearest_distance(traced, out / "nearest_distance.png")
        shown = next((m for m in config.methods if m.startswith("redsdf")), config.methods[0])
        _, frames = traced_episode(config, shown, config.seed, frames=5)
        report.episode_strip(frames, out / "episode_strip.png", f"{shown}, seed {config.seed}")
    return table
