"""Handover episodes run in parallel (resumable) and what they leave: tables, traces and pictures."""

from __future__ import annotations

import json
import os
from functools import lru_cache
from pathlib import Path

import numpy as np

from redsdf.control.apf import RepulsionConfig
from redsdf.control.loop import WatchdogConfig
from redsdf.envs.handover import HandoverConfig
from redsdf.experiments.handover.episode import run_handover
from redsdf.experiments.handover.scene import HandoverExperimentConfig, HandoverScene
from redsdf.experiments.handover.tracker import TrackerConfig
from redsdf.experiments.methods import PoIConfig
from redsdf.experiments.runner import CarryOver
from redsdf.motion.handover import HandoverMotionConfig
from redsdf.perception.ik import KeypointFitConfig


SCENE_CAMERA = {"eye": (0.45, -1.95, 1.45), "look_at": (0.72, -0.32, 1.0), "fov": 45.0}
TRACE_COLUMNS = ("t", "phase", "state", "age_s", "pose_ms", "query_ms", "control_ms", "hand_error", "hand_speed",
                 "arm_learned", "arm_exact", "gripper_learned", "gripper_exact", "left_learned", "left_exact")


@lru_cache(maxsize=1)
def _scene(setup: str) -> HandoverScene:
    """A worker process's scene, made once per set-up (a JSON string)."""
    return HandoverScene(_config(setup))


def _config(setup: str) -> HandoverExperimentConfig:
    values = json.loads(setup)
    return HandoverExperimentConfig(
        task=HandoverConfig(**values.pop("task")), motion=HandoverMotionConfig(**values.pop("motion")),
        tracker=TrackerConfig(**values.pop("tracker")),
        fit=KeypointFitConfig(**values.pop("fit")), watchdog=WatchdogConfig(**values.pop("watchdog")),
        repulsion=RepulsionConfig(**values.pop("repulsion")), close_repulsion=RepulsionConfig(**values.pop(
            "close_repulsion")), self_repulsion=RepulsionConfig(**values.pop("self_repulsion")),
        poi=PoIConfig(**values.pop("poi")), **{k: v for k, v in values.items() if k != "identity"})


def _setup(config: HandoverExperimentConfig) -> str:
    """What every episode shares, as a JSON string: all of the config but the seeds and their number, and the
    code's and the models' identity (``runner.identity``)."""
    from redsdf.experiments.runner import identity

    values = config.to_dict()
    values.pop("seed"), values.pop("episodes")
    models = {"human": config.human_model, "self": config.self_model}
    return json.dumps({**values, "identity": identity(models)}, sort_keys=True)


def handover_episode(setup: str, method: str, seed: int, trace: bool) -> dict:
    """One episode for the runner (``experiments.runner.run_episodes``): its record, the trace if asked."""
    record = run_handover(_config(setup), seed, _scene(setup))
    if not trace:
        record.pop("trace")
    return record


def run_and_report(config: HandoverExperimentConfig, out: str | os.PathLike, workers: int | None = None,
                   pictures: bool = True, progress: bool = True, carry_over: int | CarryOver = 0) -> dict:
    """The episodes and what they leave in ``out``: the episodes (resumable, ``experiments.store``; ``carry_over``
    as ``run_episodes``) and their .csv, summary.json, table.md,
    the first episode's trace.csv and, with ``pictures``, its approach strip, distances over time and the
    person's keep-out level set as a red cloud in the scene (paper Fig. 1). Returns the summary."""
    from redsdf.experiments import report
    from redsdf.experiments.runner import run_episodes

    out = Path(out)
    seeds = list(range(config.seed, config.seed + config.episodes))
    records = run_episodes(handover_episode, _setup(config), ["handover"], seeds, out,
                           workers=workers or min(os.cpu_count() or 1, config.episodes), progress=progress,
                           carry_over=carry_over)
    first = next(r for r in records if r["seed"] == config.seed)
    report.write_csv(first["trace"], out / "trace.csv", columns=TRACE_COLUMNS)
    summary = summarise_episodes(records, config)
    table = format_table(summary)
    report.write_csv(records, out / "episodes.csv", columns=EPISODE_COLUMNS)
    report.write_summary(summary, table, out, config.to_dict())
    if pictures:
        plot_distances(first["trace"], config, out / "distances.png")
        picture_episode(config, out)
    return summary


EPISODE_COLUMNS = ("seed", "handed_over", "handed_over_s", "final_approach_s", "contact",
                   "entered_keep_out_before_final", "frames_not_solved", "steps", "faults", "fallbacks",
                   "clip_clamped")


def summarise_episodes(records: list[dict], config: HandoverExperimentConfig) -> dict:
    """Over the episodes: how many handed the object over, touched, or let a point into the keep-out level set
    before the final approach; the closest approach before it; the time to hand over; each stage's time (the
    median of the episodes' medians)."""
    from redsdf.experiments.runner import contact_kinds, mean_ci

    count = len(records)
    closest = [min(r["approach_min_exact"].values()) for r in records]
    times = [r["handed_over_s"] for r in records if r["handed_over"]]
    timing = {stage: {q: round(float(np.median([r["timing_ms"][stage][q] for r in records
                                                  if r["timing_ms"][stage][q] is not None])), 3)
                      for q in ("median", "p95")} for stage in records[0]["timing_ms"]}
    return {"episodes": count, "handed_over": sum(r["handed_over"] for r in records),
            "contacts": sum(r["contact"] is not None for r in records),
            "human_contacts": contact_kinds([r.get("contact_detail") for r in records]),
            "entered_keep_out_before_final": sum(r["entered_keep_out_before_final"] for r in records),
            "closest_before_final_m": {"min": round(min(closest), 4), "median": round(float(np.median(closest)), 4)},
            "closest_in_final_m": {g: {"min": round(min(r["final_min_exact"][g] for r in records), 4),
                                       "median": round(float(np.median([r["final_min_exact"][g] for r in records])),
                                                       4)} for g in ("gripper", "arm", "left")},
            "handed_over_s": {"median": round(float(np.median(times)), 3) if times else None,
                              "mean_ci": [round(v, 3) for v in mean_ci(times)] if times else None},
            "watchdog_steps": {s: int(sum(r["watchdog"][s] for r in records)) for s in ("tracking", "braking",
                                                                                        "stopped")},
            # episodes run before these were counted read 0
            "faults": int(sum(r.get("faults", 0) for r in records)),
            "fallbacks": int(sum(r.get("fallbacks", 0) for r in records)),
            "clip_clamped": int(sum(r.get("clip_clamped", 0) for r in records)),
            "keep_out": config.keep_out, "points_of_interest": records[0]["points_of_interest"],
            "timing_ms": timing}


def format_table(summary: dict) -> str:
    """The episodes' numbers as Markdown."""
    n, timing = summary["episodes"], summary["timing_ms"]
    closest = summary["closest_before_final_m"]
    rows = [("episodes", str(n)),
            ("object handed over", f"{summary['handed_over']}/{n}"),
            ("contact with the person or itself", f"{summary['contacts']}/{n}"),
            ("contact with the person, the robot moving towards them / at rest or moving away",
             " / ".join(str(summary.get("human_contacts", {}).get(k, "-")) for k in ("robot_moving", "robot_still"))),
            (f"a point inside the {100 * summary['keep_out']:.0f} cm level set before the final approach (exact "
             "distance, true pose)", f"{summary['entered_keep_out_before_final']}/{n}"),
            ("closest point of interest before the final approach: min / median (cm)",
             f"{100 * closest['min']:.1f} / {100 * closest['median']:.1f}"),
            ("closest in the final approach, gripper / rest of the right arm / left arm: min (cm)",
             " / ".join(f"{100 * summary['closest_in_final_m'][g]['min']:.1f}" for g in ("gripper", "arm", "left"))),
            ("time to hand over: median (s)", str(summary["handed_over_s"]["median"])),
            ("control steps tracking / braking / stopped", " / ".join(str(v) for v in
                                                                      summary["watchdog_steps"].values())),
            ("fail-safe stops (control steps)", str(summary.get("faults", 0))),
            ("the person's per-link fallback answered (control steps)", str(summary.get("fallbacks", 0))),
            ("points of interest", str(summary["points_of_interest"]))]
    for stage, label in (("pose_update", "pose update (keypoints to the person's q and pose)"),
                         ("field_query", "the person's field at the points of interest"),
                         ("control_step", "the rest of the control step"),
                         ("perception_to_velocity", "perception to joint velocity")):
        rows.append((f"{label}, ms, 1 thread: median / p95", f"{timing[stage]['median']} / {timing[stage]['p95']}"))
    return "| | |\n|---|---|\n" + "".join(f"| {a} | {b} |\n" for a, b in rows)


def picture_episode(config: HandoverExperimentConfig, out: Path) -> None:
    """The first episode again in this process, with pictures: a strip of the approach and, when the final
    approach begins, the scene with the person's keep-out level set (as perceived) as a red cloud."""
    from redsdf.envs.bullet import project
    from redsdf.experiments import report

    scene = _scene(_setup(config))
    frames, shown, level = [], {round(t * config.task.control_hz) for t in (0.5, 2.0, 3.5, 4.5, 6.0, 9.0)}, []

    def observe(step: int, scene: HandoverScene, q: np.ndarray, row: dict) -> None:
        if step in shown:
            image, camera = scene.env.robot.render(**SCENE_CAMERA)
            pixels, _ = project(camera, scene.kinematics(q)["both"][0].numpy())
            frames.append((step * config.task.dt, image, pixels))
        if not level and row["phase"] == "final" and scene.loop.estimate is not None:
            level.append(_level_set_frame(scene, config, step * config.task.dt))

    run_handover(config, config.seed, scene, observer=observe)
    report.episode_strip(frames, out / "approach_strip.png", f"handover, seed {config.seed}: the points of interest "
                         "in blue")
    if level:
        report.episode_strip(level, out / "level_set.png", f"{100 * config.keep_out:.0f} cm level set of the "
                             f"perceived person ({config.human_model})", colour="tab:red", size=1)


def _level_set_frame(scene: HandoverScene, config: HandoverExperimentConfig, time_s: float):
    """(time, image, pixels) of the scene now with the keep-out level set of the person's estimate."""
    from redsdf.envs.bullet import project
    from redsdf.evaluation.level_sets import level_set_points

    estimate, field = scene.loop.estimate, scene.human_field
    radius = float(getattr(field, "radius", None) or field.metadata["body"]["radius"])
    local = level_set_points(field, field.centre, radius, estimate.q, level=config.keep_out, count=15000)
    world = local @ estimate.pose[:3, :3].T + estimate.pose[:3, 3]
    image, camera = scene.env.robot.render(**SCENE_CAMERA)
    return time_s, image, project(camera, world)[0]


def plot_distances(trace: list[dict], config: HandoverExperimentConfig, path: Path) -> None:
    """The closest exact distance of each point group to the person over time, the keep-out level, the phases
    and the watchdog's stops."""
    from redsdf.experiments.report import _figure, _save

    plt, figure, axes = _figure(1, 1, (7.5, 3.2))
    axis = axes[0][0]
    t = np.array([r["t"] for r in trace])
    for group, colour in (("arm", "tab:blue"), ("gripper", "tab:orange"), ("left", "tab:green")):
        axis.plot(t, [100 * r[f"{group}_exact"] for r in trace], color=colour, label=f"{group} (exact)")
    axis.axhline(100 * config.keep_out, color="tab:red", linestyle="--", label=f"{100 * config.keep_out:.0f} cm level")
    final = [r["t"] for r in trace if r["phase"] == "final"]
    if final:
        axis.axvspan(final[0], final[-1], color="0.9", label="final approach")
    stopped = t[[r["state"] != "tracking" for r in trace]]
    if len(stopped):
        axis.scatter(stopped, np.zeros(len(stopped)), marker="|", color="black", label="watchdog: braking/stopped")
    axis.set_xlabel("time (s)")
    axis.set_ylabel("closest distance to the person (cm)")
    axis.legend(fontsize=7, loc="upper right")
    axis.grid(alpha=0.3)
    figure.tight_layout()
    _save(plt, figure, path)
