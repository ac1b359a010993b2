"""The command line: a thin shell that fills the library's configs, calls one function, and turns errors into one line.

Longer than a module should be only because every command spells out its options here; no numerics live here.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from dataclasses import replace
from pathlib import Path

from redsdf.errors import RedsdfError


def _add_train_options(parser: argparse.ArgumentParser) -> None:
    g = parser.add_argument_group("training (defaults: paper III-A where it says)")
    g.add_argument("--epochs", type=int, help="upper bound on epochs")
    g.add_argument("--steps-per-epoch", type=int, help="optimiser steps between validations (default: a full pass)")
    g.add_argument("--batch-size", type=int)
    g.add_argument("--lr", type=float, help="Adam learning rate")
    g.add_argument("--patience", type=int, help="early stopping after this many epochs without improvement")
    g.add_argument("--hidden", type=int, help="width of the hidden layers (paper: 512)")
    g.add_argument("--layers", type=int, help="number of hidden layers (paper: 5)")
    g.add_argument("--normal-weight", type=float, help="weight of the normal term (paper: 1; default 0.01)")
    g.add_argument("--normal-loss", choices=("signed", "paper"), help="signed: ||grad d - n||^2 (default); "
                   "paper: eq. 4's projections, blind to the gradient's sign")
    g.add_argument("--normal-share", type=float, help="share of each batch's rows that carry the normal term")
    g.add_argument("--eikonal-weight", type=float, help="weight of (|grad d| - 1)^2 on those rows (default 0)")
    g.add_argument("--gamma", type=float, help="weight of the rho penalty (paper: 0.02)")
    g.add_argument("--select-on", choices=("near_mae", "total"), help="validation score that picks the "
                   "checkpoint: near-surface distance error (default) or the loss")
    g.add_argument("--no-point-weights", action="store_true", help="weigh every row 1 instead of M / M_s")
    g.add_argument("--threads", type=int, help="torch threads")
    g.add_argument("--device", help="train on this torch device (cuda, cuda:1; default cpu)")
    g.add_argument("--seed", type=int)
    g.add_argument("--max-minutes", type=float, help="stop training after this wall-clock time")
    g.add_argument("--init", metavar="MODEL", help="start from this model's weights (fine-tuning)")
    g.add_argument("--quiet", action="store_true", help="no progress bar")


def _train_config(args, base):
    """``base`` (a TrainConfig) with the training options the user gave."""
    fields = {"epochs": args.epochs, "steps_per_epoch": args.steps_per_epoch, "batch_size": args.batch_size,
              "lr": args.lr, "patience": args.patience, "threads": args.threads, "seed": args.seed,
              "max_minutes": args.max_minutes, "init": args.init, "select_on": args.select_on,
              "device": args.device}
    config = replace(base, **{k: v for k, v in fields.items() if v is not None}, progress=not args.quiet)
    model = {k: v for k, v in {"hidden": args.hidden, "layers": args.layers}.items() if v is not None}
    loss = {"normal_weight": args.normal_weight, "gamma": args.gamma, "normal_loss": args.normal_loss,
            "normal_share": args.normal_share, "eikonal_weight": args.eikonal_weight}
    loss = {k: v for k, v in loss.items() if v is not None}
    if args.no_point_weights:
        loss["use_point_weights"] = False
    return replace(config, model=replace(config.model, **model), loss=replace(config.loss, **loss))


def _data_config(args, base):
    fields = {"route": args.route, "surface_points": args.points, "views": args.views,
              "levels": tuple(args.levels) if args.levels else None, "downsample": args.downsample,
              "far_fraction": args.far_fraction,
              "seed": args.data_seed}
    return replace(base, **{k: v for k, v in fields.items() if v is not None})


def _add_data_options(parser: argparse.ArgumentParser) -> None:
    g = parser.add_argument_group("surface data (paper III-A)")
    g.add_argument("--route", choices=("dense", "sensor"), help="points from triangles, or virtual depth cameras")
    g.add_argument("--points", type=int, help="dense route: surface points drawn")
    g.add_argument("--views", type=int, help="sensor route: number of virtual cameras (authors: 14)")
    g.add_argument("--levels", type=float, nargs="+", help="augmentation levels in metres (default: the authors' "
                   "static levels scaled to the object's size)")
    g.add_argument("--downsample", type=float, help="fraction of augmented rows kept")
    g.add_argument("--far-fraction", type=float, help="far-field rows as a fraction of the augmented rows "
                   "(default 0.2; 0 gives the paper's data)")
    g.add_argument("--data-seed", type=int)


def cmd_data_mesh(args) -> None:
    from redsdf.data.dataset import SurfaceDataConfig, build_static
    from redsdf.geometry.bodies import load_body

    body = load_body(args.mesh)
    dataset = build_static(body, args.out, _data_config(args, SurfaceDataConfig()), source=str(args.mesh))
    print(f"wrote {len(dataset)} rows for '{body.name}' to {args.out}")


def _add_urdf_options(parser: argparse.ArgumentParser) -> None:
    g = parser.add_argument_group("articulated body (link and joint names take shell patterns)")
    g.add_argument("--exclude", nargs="+", metavar="LINK", help="links removed with everything below them")
    g.add_argument("--joints", nargs="+", metavar="JOINT", help="the joints of q (default: the preset's, or every "
                   "movable joint that moves geometry); the others stay at zero")
    g.add_argument("--hull-below", nargs="+", metavar="LINK", help="links whose subtree becomes one convex hull")
    g.add_argument("--up", choices=("y", "z"), help="y for models built y-up (turned to z-up)")
    g.add_argument("--range-fraction", type=float, help="configuration space: this fraction of each joint's range "
                   "either side of the reference pose (default 1: the URDF's limits)")
    g = parser.add_argument_group("generation at scale")
    g.add_argument("--configs", type=int, help="configurations")
    g.add_argument("--configs-per-shard", type=int, help="configurations per shard (the unit of resumption)")
    g.add_argument("--workers", type=int, help="local processes (default: all cores)")
    g.add_argument("--ray", metavar="ADDRESS", help="make the shards on this Ray cluster ('local': start one here)")
    g.add_argument("--allow-collisions", action="store_true", help="keep self-colliding configurations")


def _articulated_body(args, urdf: str, limits: tuple = ()):
    from redsdf.geometry.articulated import load_articulated

    overrides = {"exclude": tuple(args.exclude or ()), "joints": tuple(args.joints) if args.joints else None,
                 "hull_below": tuple(args.hull_below or ()), "up": args.up, "range_fraction": args.range_fraction,
                 "limits": tuple(limits)}
    return load_articulated(urdf, **overrides)


def _articulated_data_config(args, base):
    fields = {"configs": args.configs, "route": args.route, "surface_points": args.points, "views": args.views,
              "levels": tuple(args.levels) if args.levels else None, "downsample": args.downsample,
              "far_fraction": args.far_fraction, "seed": args.data_seed, "configs_per_shard": args.configs_per_shard}
    config = replace(base, **{k: v for k, v in fields.items() if v is not None})
    return replace(config, reject_collisions=not args.allow_collisions) if args.allow_collisions else config


def cmd_data_urdf(args, human: bool = False) -> None:
    from redsdf.data.generate import ArticulatedDataConfig, build_articulated, human_data_config

    if human and args.smpl:
        from redsdf.geometry.smpl import SmplBody, SmplSpec

        body = SmplBody(SmplSpec(args.smpl, gender=args.gender, pose_range=args.pose_range))
    else:
        body = _articulated_body(args, "human" if human else args.urdf)
    base = human_data_config() if human else ArticulatedDataConfig()
    config = _articulated_data_config(args, base)
    if getattr(args, "clips", None):
        body, config = _clip_poses(args, body, config)
    dataset = build_articulated(body, args.out, config, workers=args.workers, ray_address=args.ray)
    print(f"wrote {len(dataset)} rows of {len(dataset.configs)} configurations of '{body.name}' "
          f"({body.dof} joints) to {args.out}")


def _clip_poses(args, body, config):
    """The data's poses drawn from the frames of the clips in ``args.clips``, kept in the dataset folder
    (poses.npy), and the body's configuration space narrowed to their range so the model refuses poses far
    outside: per joint for a URDF body (BodySpec.limits), one symmetric range for a SMPL body (its pose_range)."""
    import numpy as np

    from redsdf.atomic import atomic_path
    from redsdf.motion import clip_poses, pose_limits, read_clips

    clips = [c.for_body(body.joint_names) for _, c in read_clips(args.clips)]
    path = Path(args.out) / "poses.npy"
    if not path.is_file():
        with atomic_path(path) as tmp:
            with open(tmp, "wb") as handle:
                np.save(handle, clip_poses(clips, config.configs, seed=config.seed))
    poses = np.load(path)
    if getattr(body.spec, "kind", "") == "smpl":
        from redsdf.geometry.smpl import SmplBody

        body = SmplBody(replace(body.spec, pose_range=float(np.abs(poses).max()) + args.pose_margin))
    else:
        body = _articulated_body(args, "human", limits=pose_limits(poses, body.joint_names, args.pose_margin))
    return body, replace(config, poses=str(path.resolve()))


def cmd_data_human(args) -> None:
    cmd_data_urdf(args, human=True)


def cmd_clips(args) -> None:
    import math

    if args.bvh:
        from redsdf.motion.bvh import read_joint_map
        from redsdf.motion.retarget import RetargetConfig, import_bvh_files

        joint_map = read_joint_map(args.joint_map) if args.joint_map else None
        config = RetargetConfig(fps=args.fps, place=args.place)
        for path, report in import_bvh_files(args.bvh, args.out, config, joint_map, height=args.height):
            errors = sorted(report.bone_error_deg.items(), key=lambda item: -item[1][0])
            print(f"{path}: {report.frames} frames at {config.fps:g} Hz, {report.joint_map} names, scale "
                  f"{report.scale:.4g} m per unit; bone direction error mean {errors[0][1][0]:.1f} deg at worst "
                  f"({errors[0][0]}); {len(report.clamped)} joints clamped")
        return
    if args.amass:
        from redsdf.geometry.smpl import SmplBody, SmplSpec
        from redsdf.motion import write_clip
        from redsdf.motion.amass import read_amass

        if not args.smpl:
            raise RedsdfError("--amass needs --smpl MODEL_DIR (the SMPL body the clips pose)")
        if args.height is not None:
            raise RedsdfError("--height does not apply to --amass: the clips pose your SMPL body at its own shape")
        body = SmplBody(SmplSpec(args.smpl, pose_range=math.pi))
        files = sorted(Path(args.amass).glob("*.npz"))
        if not files:
            raise RedsdfError(f"no AMASS files (*.npz) in {args.amass}")
        for file in files:
            write_clip(read_amass(file, body, every=args.every), Path(args.out) / file.name)
        print(f"wrote {len(files)} clips to {args.out}")
        return
    from redsdf.motion.pick_place import motion_config, write_clips

    if args.count < 1:
        raise RedsdfError(f"--count must be at least 1, got {args.count}")
    paths = write_clips(args.out, list(range(args.seed, args.seed + args.count)),
                        motion_config(args.motion, args.seconds), workers=args.workers or os.cpu_count() or 1,
                        progress=not args.quiet, motion=args.motion, height=args.height)
    print(f"wrote {len(paths)} {args.motion} clips to {args.out}")


def cmd_train(args) -> None:
    from redsdf.training.train import TrainConfig, train

    model = train(args.data, args.out, _train_config(args, TrainConfig()))
    record = model.metadata["training"]
    if os.environ.get("RANK", "0") == "0":  # under torchrun, one process reports
        print(f"best epoch {record['best_epoch']}, validation {record['selected_on']} {record['best_val_score']:.3e}; "
              f"model in {args.out}")


def cmd_eval(args) -> None:
    import redsdf
    from redsdf.evaluation.evaluate import EvalConfig, evaluate, evaluate_configurations, format_report, write_report
    from redsdf.evaluation.evaluate import body_for, check_body

    model = redsdf.load(args.model)
    body = body_for(model, args.mesh)
    check_body(model, body, force=args.force)
    config = EvalConfig(seed=args.seed)
    if args.points:
        config = replace(config, near_points=args.points, mid_points=args.points // 2, far_points=args.points // 2)
    if args.no_chamfer:
        config = replace(config, chamfer_resolution=0)
    if body.dof:
        report = evaluate_configurations(model, body, _held_out(args, model, body), config, progress=True)
    else:
        report = evaluate(model, body, config=config)
    write_report(report, args.json, args.markdown)
    if args.record:
        from redsdf.fitting.fit import record_evaluation

        record_evaluation(model, Path(args.model), report)
    print(format_report(report), end="")


def _held_out(args, model, body):
    """Configurations training never saw: the test split of the training data, or fresh ones."""
    import numpy as np

    from redsdf.fitting.fit import held_out_configurations

    if args.clips:
        from redsdf.motion import clip_poses, read_clips

        clips = [c.for_body(body.joint_names) for _, c in read_clips(args.clips)]
        return clip_poses(clips, args.configs, seed=args.seed)
    if args.test_split:
        from redsdf.data.dataset import Dataset

        record = model.metadata.get("training", {})
        if "data_path" not in record:
            raise RedsdfError("this model was not trained on configurations (a per-link model learns each link "
                              "alone): evaluate it on fresh ones, --configs N")
        dataset = Dataset(record["data_path"])
        split = dataset.split(tuple(record["config"]["split"]), seed=record["config"]["seed"])
        return dataset.configs[np.unique(dataset.column("config")[split.test])]
    return held_out_configurations(body, args.configs, args.seed)


def cmd_plot(args) -> None:
    import redsdf
    from redsdf.evaluation.evaluate import body_for
    from redsdf.evaluation.pictures import write_pictures

    model = redsdf.load(args.model)
    body = body_for(model, args.mesh)
    q = None
    if body.dof:
        q = body.check_q(args.q if args.q else body.default_q)[0]
        body = body.posed(q)
    for path in write_pictures(model, body, args.out, q=q, resolution=args.resolution,
                               mesh_resolution=args.mesh_resolution, level=args.level):
        print(path)


def cmd_fit(args) -> None:
    from redsdf.evaluation.evaluate import format_report
    from redsdf.fitting.fit import budget, fit

    if args.mesh == "urdf":
        if not args.urdf:
            raise RedsdfError("fit urdf needs a URDF file or robot name: redsdf fit urdf URDF_OR_NAME --out MODEL")
        return cmd_fit_urdf(args)
    if args.kind == "links":
        raise RedsdfError("--kind links composes the links of an articulated body: redsdf fit urdf URDF_OR_NAME "
                          "--out MODEL --kind links")
    if args.urdf:
        raise RedsdfError(f"unexpected argument '{args.urdf}' after the mesh; did you mean: redsdf fit urdf {args.urdf}?")
    config = budget(args.budget)
    config = replace(config, data=_data_config(args, config.data), train=_train_config(args, config.train))
    if args.train_minutes is not None:
        config = replace(config, train_minutes=args.train_minutes)
    report = fit(args.mesh, args.out, config)
    print(format_report(report), end="")
    print(f"model, report and pictures in {args.out}")


def cmd_fit_urdf(args) -> None:
    from redsdf.evaluation.evaluate import format_report
    from redsdf.fitting.fit import articulated_budget, fit_articulated

    body = _articulated_body(args, args.urdf)
    if args.kind == "links":
        return _fit_links(args, body)
    config = articulated_budget(args.budget)
    config = replace(config, data=_articulated_data_config(args, config.data),
                     train=_train_config(args, config.train), workers=args.workers)
    if args.train_minutes is not None:
        config = replace(config, train_minutes=args.train_minutes)
    if args.eval_configs is not None:
        config = replace(config, eval_configs=args.eval_configs)
    report = fit_articulated(body, args.out, config, ray_address=args.ray)
    print(format_report(report), end="")
    print(f"model, report and pictures in {args.out}")


def _fit_links(args, body) -> None:
    from redsdf.evaluation.evaluate import format_report
    from redsdf.fitting.links import fit_links, link_budget

    config = link_budget(args.budget)
    config = replace(config, data=_data_config(args, config.data), train=_train_config(args, config.train))
    for name in ("train_minutes", "eval_configs"):
        if getattr(args, name) is not None:
            config = replace(config, **{name: getattr(args, name)})
    if args.smooth is not None:
        config = replace(config, composition=replace(config.composition, smooth=args.smooth))
    if args.max_area is not None:
        config = replace(config, max_area=args.max_area if args.max_area > 0 else None)
    config = replace(config, workers=args.workers or os.cpu_count() or 1)
    report = fit_links(body, args.out, config)
    print(format_report(report), end="")
    print(f"per-link model, report and pictures in {args.out}")


def cmd_compare(args) -> None:
    from redsdf.fitting.compare import CompareConfig, compare, format_table
    from redsdf.data.dataset import SurfaceDataConfig
    from redsdf.evaluation.evaluate import EvalConfig

    config = CompareConfig(methods=tuple(m.strip() for m in args.methods.split(",")), minutes=args.minutes,
                           data=_data_config(args, SurfaceDataConfig()), threads=args.threads,
                           seeds=tuple(args.seeds), progress=not args.quiet)
    if args.eval_points:
        config = replace(config, eval=EvalConfig(near_points=args.eval_points, mid_points=args.eval_points // 2,
                                                 far_points=args.eval_points // 2))
    if args.tiny:
        config = replace(config, batch_size=256, steps_per_epoch=3, picture_resolution=32, mesh_resolution=32,
                         data=replace(config.data, surface_points=2000, deepsdf_points=5000),
                         eval=EvalConfig(near_points=2000, mid_points=1000, far_points=1000, chamfer_resolution=32,
                                         chamfer_points=2000))
    reports = compare(args.mesh, args.out, config)
    print(format_table(reports), end="")
    print(f"table, models and figure grid in {args.out}")


def cmd_bench(args) -> None:
    from redsdf.atomic import write_text
    from redsdf.evaluation.bench import benchmark, compare_models, format_benchmark, format_comparison

    if args.compare:
        result = compare_models(args.compare, points=args.points, repeats=args.repeats, threads=args.threads[0])
        if args.json:
            write_text(args.json, json.dumps(result, indent=1))
        print(format_comparison(result), end="")
        return
    result = benchmark(threads=tuple(args.threads), repeats=args.repeats, points=args.points, hidden=args.hidden,
                       layers=args.layers, model=args.model, mesh=args.mesh)
    if args.json:
        write_text(args.json, json.dumps(result, indent=1))
    print(format_benchmark(result), end="")


def cmd_wbc(args) -> None:
    from redsdf.envs.wbc import WholeBodyTaskConfig
    from redsdf.experiments.wbc import WholeBodyExperimentConfig, run_and_report

    methods = tuple(m for group in args.methods for m in group.split(",") if m)
    config = WholeBodyExperimentConfig(episodes=args.episodes, seed=args.seed, model=args.model,
                                       links_model=args.links_model, combine=args.combine, profile=args.profile,
                                       max_acceleration=args.max_acceleration, max_jerk=args.max_jerk,
                                       task=WholeBodyTaskConfig(episode_s=args.episode_seconds, drive=args.drive,
                                                                contact_depth=args.contact_depth),
                                       **({"methods": methods} if methods else {}))
    table = run_and_report(config, args.out, workers=args.workers, ray_address=args.ray, progress=not args.quiet,
                           pictures=not args.no_pictures, carry_over=_carry_over(args))
    print(table, end="")
    print(f"episodes, table and pictures in {args.out}")


def cmd_hri(args) -> None:
    from redsdf.envs.hri import SharedWorkspaceConfig
    from redsdf.experiments.hri import HriExperimentConfig, run_and_report

    from redsdf.control.separation import SeparationConfig

    methods = tuple(m for group in args.methods for m in group.split(",") if m)
    separation = SeparationConfig(reaction_s=args.reaction_time, stopping_s=args.stopping_time,
                                  estimate_error_m=args.estimate_error,
                                  slow_within_m=args.slow_within if args.slow_within > 0 else None)
    config = HriExperimentConfig(episodes=args.episodes, seed=args.seed, self_model=args.self_model,
                                 human_model=args.human_model, clips=args.clips, combine=args.combine,
                                 motion=args.motion, separation=separation, profile=args.profile,
                                 max_acceleration=args.max_acceleration, max_jerk=args.max_jerk,
                                 task=SharedWorkspaceConfig(episode_s=args.episode_seconds, drive=args.drive,
                                                            human_height=args.height,
                                                            contact_depth=args.contact_depth,
                                                            interpolate_person=args.interpolate_person),
                                 **({"methods": methods} if methods else {}))
    table = run_and_report(config, args.out, workers=args.workers, ray_address=args.ray, progress=not args.quiet,
                           pictures=not args.no_pictures, carry_over=_carry_over(args))
    print(table, end="")
    print(f"episodes, table and pictures in {args.out}")


def cmd_handover(args) -> None:
    from redsdf.envs.handover import HandoverConfig
    from redsdf.experiments.handover import HandoverExperimentConfig, TrackerConfig, format_table, run_and_report

    outage = None if args.no_outage else tuple(args.outage)
    tracker = TrackerConfig(format=args.format, noise=args.noise, dropout=args.dropout, latency_s=args.latency,
                            outage=outage)
    config = HandoverExperimentConfig(seed=args.seed, episodes=args.episodes,
                                      task=HandoverConfig(episode_s=args.seconds, human_height=args.height),
                                      tracker=tracker, keep_out=args.keep_out, human_model=args.human_model,
                                      threads=args.threads, clips=args.clips)
    summary = run_and_report(config, args.out, workers=args.workers, pictures=not args.no_pictures,
                             progress=not args.quiet, carry_over=_carry_over(args))
    print(format_table(summary), end="")
    print(f"episodes, table, the first episode's trace and pictures in {args.out}")


def cmd_track(args) -> None:
    from redsdf.atomic import write_text
    from redsdf.geometry.articulated import load_human
    from redsdf.motion.clip import write_clip
    from redsdf.perception.ik import KeypointFitConfig, KeypointFitter
    from redsdf.perception.keypoints import read_keypoints

    source = Path(args.keypoints)
    if source.suffix in (".npz", ".json"):
        keypoints = read_keypoints(source)
    else:
        from redsdf.perception.rosbag import read_marker_bag

        keypoints = read_marker_bag(source, topic=args.topic, format=args.format or "azure-kinect", body=args.body)
    if args.transform:
        keypoints = keypoints.transformed(_read_transform(args.transform))
    config = KeypointFitConfig.original() if args.single_iteration else KeypointFitConfig(size=args.size)
    fitter = KeypointFitter(load_human(args.height), keypoints.names, args.format, config)
    track = fitter.track(keypoints)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    track.write(out / "track.npz")
    scale, segments = fitter.size
    summary = {**track.summary(), "size": {"height_m": args.height, "scale": scale, "segments": segments}}
    write_text(out / "fit.json", json.dumps(summary, indent=1))
    if summary["solved"]:
        write_clip(track.to_clip(), out / "clip.npz")
    print(f"{summary['solved']} of {summary['frames']} frames solved; keypoint fit error mean {summary['mean_mm']} "
          f"mm, median {summary['median_mm']} mm, p95 {summary['p95_mm']} mm")
    for frame, reason in list(summary["not_solved"].items())[:5]:
        print(f"  frame {frame} not solved: {reason}")
    print(f"poses (track.npz), clip (clip.npz) and fit errors (fit.json) in {out}")


def _add_command_shaping_options(parser: argparse.ArgumentParser, config_type: type) -> None:
    """--combine, --profile, --max-acceleration, --max-jerk (``CommandShaping``), defaults from the experiment's
    config."""
    from redsdf.control.apf import COMBINATIONS, PROFILES

    parser.add_argument("--combine", choices=COMBINATIONS, default=config_type.combine, help="a point's pushes over "
                        "its obstacles: their mean (eq. 7), the mean over those within kappa, or faded: that mean "
                        "with weights fading out towards kappa (no jump)")
    parser.add_argument("--profile", choices=PROFILES, default=config_type.profile, help="every push's speed over "
                        "distance: eq. 6's linear one, or smooth: v_bar (1 - d / kappa)^2, its slope continuous at "
                        "kappa")
    parser.add_argument("--max-acceleration", type=float, metavar="RAD_S2", help="bound each joint's command "
                        "change per step to this acceleration (default: unbounded, as the paper)")
    parser.add_argument("--max-jerk", type=float, metavar="RAD_S3", help="bound each joint's change of the change "
                        "to this jerk")


def _add_contact_depth_option(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--contact-depth", type=float, default=0.0, metavar="M", help="overlaps deeper than this "
                        "are contacts, metres (default 0: any overlap in any physics sub-step; 0.001, the earlier "
                        "tables' 1 mm rule); the tables report both counts either way")


def _add_carry_over_option(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--carry-over", type=int, default=0, metavar="N", help="continue a folder run by other "
                        "code: first replay its N first seeds of every method under this code, and go on only if "
                        "every one plays alike (steps, contact, outcome, smoothness; not timings); the code is then "
                        "kept in the folder's codes.json, also where the folder holds every episode asked for "
                        "(default 0: other code is refused, or only reads a full folder)")
    parser.add_argument("--reference", metavar="FOLDER", help="with --carry-over, compare the replay with FOLDER's "
                        "episodes in place of the folder's: the same set-up run by the folder's code on this machine "
                        "(its episodes replay alike only on the kind of CPU that ran them)")


def _carry_over(args):
    from redsdf.errors import InputError
    from redsdf.experiments.runner import CarryOver

    if args.reference and args.carry_over <= 0:
        raise InputError("--reference compares a --carry-over replay: give --carry-over N too")
    return CarryOver(args.carry_over, args.reference)


def _add_height_option(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--height", type=float, help="the person's height in metres: the default human scaled, and "
                        "its field and keypoint fit with it (default: the default human's own 1.787 m)")


def _read_transform(path: str):
    """A (4, 4) pose from a .npy file or a text file of 16 numbers."""
    import numpy as np

    from redsdf.errors import InputError

    try:
        values = np.load(path) if str(path).endswith(".npy") else np.loadtxt(path)
    except (OSError, ValueError) as exc:
        raise InputError(f"cannot read the transform {path}: {exc}") from None
    if np.size(values) != 16:
        raise InputError(f"the transform {path} must hold 16 numbers (a 4 x 4 pose), got {np.size(values)}")
    return np.asarray(values, dtype=np.float64).reshape(4, 4)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="redsdf", description="Regularized deep signed distance fields (ReDSDF).")
    commands = parser.add_subparsers(dest="command", required=True)

    data = commands.add_parser("data", help="make training data").add_subparsers(dest="kind", required=True)
    mesh = data.add_parser("mesh", help="surface data of a static mesh (or a demo object: table, human)")
    mesh.add_argument("mesh")
    mesh.add_argument("--out", required=True, help="dataset folder")
    _add_data_options(mesh)
    mesh.set_defaults(run=cmd_data_mesh)
    urdf = data.add_parser("urdf", help="per-configuration data of a robot: a URDF, a preset (tiago, tiago-self, "
                           "human) or an example-robot-data name (ur5, panda...)")
    urdf.add_argument("urdf", metavar="URDF_OR_NAME")
    urdf.add_argument("--out", required=True, help="dataset folder (an interrupted run there resumes)")
    _add_urdf_options(urdf)
    _add_data_options(urdf)
    urdf.set_defaults(run=cmd_data_urdf)
    human = data.add_parser("human", help="per-pose data of example-robot-data's human (36 joints, y-up turned z-up)")
    human.add_argument("--out", required=True, help="dataset folder (an interrupted run there resumes)")
    human.add_argument("--smpl", metavar="MODEL_DIR", help="a SMPL body instead, from your model files (folder "
                       "with smpl/SMPL_NEUTRAL.pkl; licence-gated, never shipped; needs pip install smplx)")
    human.add_argument("--gender", default="neutral", choices=("neutral", "female", "male"), help="with --smpl")
    human.add_argument("--clips", metavar="DIR", help="draw the poses from the frames of these clips (redsdf clip "
                       "files, `redsdf clips`) instead of uniformly; the model then accepts their range")
    human.add_argument("--pose-margin", type=float, default=0.1, help="with --clips: radians added on each side "
                       "of the clips' range of each joint")
    human.add_argument("--pose-range", type=float, default=0.5, help="with --smpl: radians per axis-angle "
                       "component of the sampled body poses")
    _add_urdf_options(human)
    _add_data_options(human)
    human.set_defaults(run=cmd_data_human)

    tr = commands.add_parser("train", help="train a ReDSDF on a dataset")
    tr.add_argument("data")
    tr.add_argument("--out", required=True, help="model folder (resumes an interrupted training there)")
    _add_train_options(tr)
    tr.set_defaults(run=cmd_train)

    ev = commands.add_parser("eval", help="evaluate a model against exact ground truth")
    ev.add_argument("model")
    ev.add_argument("--mesh", help="mesh or demo name (default: the one recorded in the checkpoint)")
    ev.add_argument("--json", required=True, help="report file (JSON)")
    ev.add_argument("--markdown", help="also write the table as markdown here")
    ev.add_argument("--points", type=int, help="near-surface query points (mid and far get half each)")
    ev.add_argument("--no-chamfer", action="store_true", help="skip the Chamfer distance (marching cubes)")
    ev.add_argument("--seed", type=int, default=1)
    ev.add_argument("--force", action="store_true", help="evaluate even if the mesh is not the one trained on")
    ev.add_argument("--configs", type=int, default=200, help="articulated bodies: fresh held-out configurations")
    ev.add_argument("--test-split", action="store_true", help="articulated bodies: the test configurations of the "
                    "training data instead")
    ev.add_argument("--clips", metavar="DIR", help="articulated bodies: --configs poses drawn from the frames of "
                    "these clips (held-out motions) instead")
    ev.add_argument("--record", action="store_true", help="also keep the report in the model folder (eval.json, "
                    "eval.md) and its summary in model.json")
    ev.set_defaults(run=cmd_eval)

    pl = commands.add_parser("plot", help="pictures of a model: slices, 0-level mesh, 20 cm level set")
    pl.add_argument("model")
    pl.add_argument("--out", required=True, help="folder for the pictures")
    pl.add_argument("--mesh", help="mesh or demo name (default: the one recorded in the checkpoint)")
    pl.add_argument("--resolution", type=int, default=300, help="pixels per side of the slices")
    pl.add_argument("--mesh-resolution", type=int, default=128, help="marching-cubes grid per side")
    pl.add_argument("--level", type=float, default=0.2, help="distance of the level-set point cloud, metres "
                    "(paper Fig. 1: 0.2)")
    pl.add_argument("--q", type=float, nargs="+", help="configuration of an articulated body (default: zero)")
    pl.set_defaults(run=cmd_plot)

    from redsdf.fitting.compare import VARIANTS

    cp = commands.add_parser("compare", help="ReDSDF, its ablations, DeepSDF and ECoMaNN on one mesh, same budget")
    cp.add_argument("mesh", help="mesh file or demo name (table, human)")
    cp.add_argument("--out", required=True, help="folder for the models, the table and the figure grid")
    cp.add_argument("--methods", default="redsdf,deepsdf,ecomann", help=f"comma-separated, of: {', '.join(VARIANTS)}")
    cp.add_argument("--minutes", type=float, default=5.0, help="training wall-clock time per method")
    cp.add_argument("--seeds", type=int, nargs="+", default=[0], help="one training per method and seed; the "
                    "table gives mean +- standard deviation")
    cp.add_argument("--eval-points", type=int, help="near-surface evaluation points (mid and far get half each)")
    cp.add_argument("--threads", type=int, help="torch threads")
    cp.add_argument("--tiny", action="store_true", help="tiny data, evaluation and pictures (for tests)")
    cp.add_argument("--quiet", action="store_true", help="no progress bar")
    _add_data_options(cp)
    cp.set_defaults(run=cmd_compare)

    bn = commands.add_parser("bench", help="time distance queries: fast path, autograd, matmul roofline, mesh")
    bn.add_argument("--model", help="checkpoint to time (default: a random network of the paper's size)")
    bn.add_argument("--threads", type=int, nargs="+", default=[1, 2], help="torch thread counts, in turn")
    bn.add_argument("--repeats", type=int, default=200, help="timed calls per method")
    bn.add_argument("--points", type=int, default=132, help="points per query (paper: 132 points of interest)")
    bn.add_argument("--hidden", type=int, default=512, help="width of the random network")
    bn.add_argument("--layers", type=int, default=5, help="hidden layers of the random network")
    bn.add_argument("--mesh", choices=("table", "human"), help="also time the exact distance to this demo object")
    bn.add_argument("--compare", nargs="+", metavar="MODEL", help="instead: time these checkpoints of one body "
                    "(a single network, a per-link model...) against the body's exact distance, same points and q, "
                    "at the first of --threads")
    bn.add_argument("--json", help="also write the numbers here")
    bn.set_defaults(run=cmd_bench)

    cl = commands.add_parser("clips", help="human motion clips: pick-and-place motions of the default human at "
                             "the shared-workspace table, AMASS files for a SMPL body, or BVH motion capture for "
                             "the default human")
    cl.add_argument("--out", required=True, help="folder for the clips (clips already there are kept)")
    cl.add_argument("--count", type=int, default=10, help="generated clips")
    cl.add_argument("--seed", type=int, default=0, help="first clip's seed (the HRI experiment uses 0 up; the "
                    "shipped human-motion model was trained on 1000000 up)")
    cl.add_argument("--seconds", type=float, default=32.0, help="length of each generated clip")
    from redsdf.motion.pick_place import MOTIONS

    cl.add_argument("--motion", choices=MOTIONS, default="pick-place", help="generated clips: everyday "
                    "pick-and-place, or fast: tempo up to 3 times, sudden reaches, side steps along the table and arm "
                    "swings with the hand at 4 to 8 m/s (60 Hz)")
    cl.add_argument("--workers", type=int, help="local processes (default: all cores)")
    cl.add_argument("--amass", metavar="DIR", help="convert the AMASS .npz files here instead (needs --smpl)")
    cl.add_argument("--smpl", metavar="MODEL_DIR", help="with --amass: your SMPL model files")
    cl.add_argument("--every", type=int, default=4, help="with --amass: keep every n-th frame (120 Hz -> 30 Hz)")
    cl.add_argument("--bvh", metavar="FILE_OR_DIR", help="convert these BVH motion captures (a file, or a folder's "
                    "*.bvh) onto the default human instead: CMU, Mixamo, Biovision-style and redsdf names are "
                    "recognised")
    cl.add_argument("--joint-map", metavar="FILE", help="with --bvh: a JSON object from roles (Hips, Spine, Chest, "
                    "Neck, Head, LeftShoulder, LeftArm, LeftForeArm, LeftHand, LeftUpLeg, LeftLeg, LeftFoot, LeftToe "
                    "and Right...) to the file's joint names")
    from redsdf.motion.retarget import PLACES, RetargetConfig

    cl.add_argument("--fps", type=float, default=RetargetConfig.fps, help="with --bvh: the clips' frame rate "
                    "(default: the generated clips')")
    cl.add_argument("--place", choices=PLACES, default=RetargetConfig.place,
                    help="with --bvh: where the person is: as recorded; in place (the pelvis kept over the origin); "
                    "across the table facing the robot, in place; or walking along the table's far side")
    cl.add_argument("--height", type=float, help="the person's height in metres, generated and BVH clips alike: "
                    "the default human scaled, its motion made for that body and the height kept in each clip "
                    "(default: the default human's own 1.787 m)")
    cl.add_argument("--quiet", action="store_true", help="no progress bar")
    cl.set_defaults(run=cmd_clips)

    from redsdf.envs.bullet import DRIVES
    from redsdf.envs.wbc import WholeBodyTaskConfig
    from redsdf.experiments.methods import METHODS, OPTIONS
    from redsdf.experiments.wbc import WholeBodyExperimentConfig

    wb = commands.add_parser("wbc", help="whole-body control of TIAGo++: every method on the same targets, the "
                             "paper's Table I (top)")
    wb.add_argument("--episodes", type=int, default=1000, help="episodes per method (paper: 1000)")
    wb.add_argument("--methods", nargs="+", default=[], help=f"of: {', '.join(METHODS)}, or DISTANCE:KAPPA:V_BAR "
                    "(default: the paper's five, the learned field of both kinds); options after a method: "
                    f"{', '.join('+' + o for o in OPTIONS if o != 'speed')} (+margin a learned field's only)")
    wb.add_argument("--out", required=True, help="folder for episodes, table and pictures (an interrupted run "
                    "there resumes)")
    wb.add_argument("--seed", type=int, default=0, help="first episode's seed (the presets were tuned on 100000 up)")
    wb.add_argument("--model", default=WholeBodyExperimentConfig.model, help="the TIAGo++ self-collision model of "
                    "the redsdf methods (one network d(x, q))")
    wb.add_argument("--links-model", default=WholeBodyExperimentConfig.links_model, help="the per-link TIAGo++ "
                    "self-collision model of the perlink methods")
    _add_contact_depth_option(wb)
    wb.add_argument("--episode-seconds", type=float, default=30.0, help="episode length (paper: 30 s)")
    wb.add_argument("--drive", choices=DRIVES, default=WholeBodyTaskConfig.drive, help="how pybullet's motors "
                    "follow the command: velocity control (exactly), position targets with the velocity (1.2 times "
                    "it) or position targets alone (0.34 times it)")
    _add_command_shaping_options(wb, WholeBodyExperimentConfig)
    wb.add_argument("--workers", type=int, help="local processes (default: all cores)")
    wb.add_argument("--ray", metavar="ADDRESS", help="run the episodes on this Ray cluster ('local' starts one)")
    _add_carry_over_option(wb)
    wb.add_argument("--no-pictures", action="store_true", help="only episodes and the table")
    wb.add_argument("--quiet", action="store_true", help="no progress bar")
    wb.set_defaults(run=cmd_wbc)

    from redsdf.control.separation import SeparationConfig
    from redsdf.envs.hri import SharedWorkspaceConfig
    from redsdf.experiments.hri import METHODS as HRI_METHODS
    from redsdf.experiments.hri import HriExperimentConfig
    from redsdf.motion.pick_place import MOTIONS

    hr = commands.add_parser("hri", help="the shared workspace: TIAGo++ reaches 9 targets beside a person doing "
                             "pick-and-place, every method on the same targets and clips, the paper's Table I (bottom)")
    hr.add_argument("--episodes", type=int, default=1000, help="episodes per method (paper: 1000)")
    hr.add_argument("--methods", nargs="+", default=[], help=f"of: {', '.join(HRI_METHODS)}, or DISTANCE:KAPPA:V_BAR "
                    "(default: the paper's five); options after a method: "
                    f"{', '.join('+' + o for o in OPTIONS)} ('+speed' keeps the person at a protective separation "
                    "distance by its speed, '+margin' queries a learned field conservatively)")
    hr.add_argument("--out", required=True, help="folder for episodes, clips, table and pictures (an interrupted run "
                    "there resumes)")
    hr.add_argument("--clips", metavar="DIR", help="replay your own clips (redsdf clip files, the default human's "
                    "joints) instead of generating one per episode; episode k plays clip k mod their number")
    hr.add_argument("--motion", choices=MOTIONS, default=HriExperimentConfig.motion, help="the generated clips "
                    "without --clips: everyday pick-and-place, or fast: tempo up to 3 times, sudden reaches, side "
                    "steps and arm swings at 4 to 8 m/s")
    hr.add_argument("--seed", type=int, default=0, help="first episode's seed (the presets were tuned on 100000 up)")
    separation = SeparationConfig()
    hr.add_argument("--reaction-time", type=float, default=separation.reaction_s, metavar="S", help="the +speed "
                    "methods' separation: the robot's reaction time T_r, seconds")
    hr.add_argument("--stopping-time", type=float, default=separation.stopping_s, metavar="S", help="the robot's "
                    "stopping time T_s, seconds")
    hr.add_argument("--estimate-error", type=float, default=separation.estimate_error_m, metavar="M",
                    help="the person's pose estimate's error Z, metres (0 for replayed clips)")
    hr.add_argument("--slow-within", type=float, default=separation.slow_within_m, metavar="M", help="the "
                    "attraction slows linearly to 0 as the separation beyond the protective distance falls from "
                    "this to 0, metres (0: no speed scaling)")
    hr.add_argument("--self-model", default="tiago-self-links", help="the TIAGo++ self-collision model")
    hr.add_argument("--human-model", default=HriExperimentConfig.human_model, help="the person's field of the redsdf "
                    "methods (a single network d(x, q) is answered by the per-link human outside its range)")
    hr.add_argument("--episode-seconds", type=float, default=30.0, help="episode length (paper: 30 s)")
    _add_contact_depth_option(hr)
    _add_height_option(hr)
    hr.add_argument("--drive", choices=DRIVES, default=SharedWorkspaceConfig.drive, help="how pybullet's motors "
                    "follow the command: velocity control (exactly), position targets with the velocity (1.2 times "
                    "it) or position targets alone (0.34 times it)")
    hr.add_argument("--interpolate-person", action="store_true", help="pose the person at the control rate, "
                    "interpolated between the clip's frames (default: each 30 Hz frame held, as the authors)")
    _add_command_shaping_options(hr, HriExperimentConfig)
    hr.add_argument("--workers", type=int, help="local processes (default: all cores)")
    hr.add_argument("--ray", metavar="ADDRESS", help="run the episodes on this Ray cluster ('local' starts one)")
    _add_carry_over_option(hr)
    hr.add_argument("--no-pictures", action="store_true", help="only episodes and the table")
    hr.add_argument("--quiet", action="store_true", help="no progress bar")
    hr.set_defaults(run=cmd_hri)

    from redsdf.perception.keypoints import FORMATS as KEYPOINT_FORMATS

    ho = commands.add_parser("handover", help="the handover of Fig. 1 in simulation: a simulated body tracker, the "
                             "keypoint IK, the person's field on the robot under a watchdog, TIAGo++ bringing an "
                             "object to the person's hand outside the 20 cm level set")
    ho.add_argument("--out", required=True, help="folder for the episodes, the table, the first episode's per-step "
                    "trace and the pictures (an interrupted run there resumes)")
    ho.add_argument("--seed", type=int, default=0, help="the first episode's seed: the person's stance and reach, "
                    "the tracker's noise")
    ho.add_argument("--episodes", type=int, default=1, help="episodes on seeds SEED, SEED + 1, ... (resumable)")
    ho.add_argument("--clips", metavar="DIR", help="the person replays your clips (redsdf clip files, e.g. from "
                    "redsdf clips --bvh) instead of a generated handover; episode k plays clip k mod their number")
    ho.add_argument("--workers", type=int, help="local processes (default: all cores, at most one per episode)")
    ho.add_argument("--seconds", type=float, default=10.0, help="episode length")
    ho.add_argument("--format", default="azure-kinect", choices=tuple(KEYPOINT_FORMATS), help="the tracker's keypoints")
    ho.add_argument("--noise", type=float, default=0.02, help="keypoint noise, metres per axis")
    ho.add_argument("--dropout", type=float, default=0.2, help="share of keypoints missing from each frame")
    ho.add_argument("--latency", type=float, default=0.03, help="seconds from capture to the estimate")
    ho.add_argument("--outage", type=float, nargs=2, default=(3.2, 3.8), metavar=("START", "END"),
                    help="seconds with no tracker frames (the watchdog brakes and stops the robot)")
    ho.add_argument("--no-outage", action="store_true", help="frames throughout")
    ho.add_argument("--keep-out", type=float, default=0.20, help="the person's level set (metres) no point of "
                    "interest enters before the final approach (Fig. 1: 20 cm)")
    ho.add_argument("--human-model", default="human-links", help="the person's field (a single network d(x, q) is "
                    "answered by the per-link human outside its range)")
    ho.add_argument("--threads", type=int, default=1, help="torch threads (timings are reported for this many)")
    _add_height_option(ho)
    _add_carry_over_option(ho)
    ho.add_argument("--no-pictures", action="store_true", help="only the summary and the trace")
    ho.add_argument("--quiet", action="store_true", help="no progress bar")
    ho.set_defaults(run=cmd_handover)

    tk = commands.add_parser("track", help="a body tracker's 3D keypoints (a keypoint file or a ROS bag) to the "
                             "default human's poses: a clip and the fit errors")
    tk.add_argument("keypoints", help="a keypoint file (.npz or .json, see redsdf.perception.keypoints) or a ROS 1 "
                    ".bag / ROS 2 bag folder with a visualization_msgs/MarkerArray topic (Azure Kinect's layout)")
    tk.add_argument("--out", required=True, help="folder for track.npz, clip.npz and fit.json")
    tk.add_argument("--format", choices=tuple(KEYPOINT_FORMATS), help="the keypoints' names (default: told by the "
                    "file's names; azure-kinect for a bag)")
    tk.add_argument("--topic", help="the bag's marker topic (default: its only MarkerArray topic)")
    tk.add_argument("--body", type=int, help="the tracked body id in the bag (default: the one seen most)")
    tk.add_argument("--transform", metavar="FILE", help="a 4 x 4 pose (.npy or 16 numbers in text) taking the "
                    "keypoints' frame to the world (z up)")
    _add_height_option(tk)
    tk.add_argument("--size", choices=("fixed", "scale", "segments"), default="scale", help="the person's size: "
                    "as --height says (fixed), or estimated from the first frames as one factor (scale) or per "
                    "segment (segments)")
    tk.add_argument("--single-iteration", action="store_true", help="the fit as first shipped: one iteration a "
                    "frame, quadratic smoothing, the size fixed (it lags fast motion)")
    tk.set_defaults(run=cmd_track)

    ft = commands.add_parser("fit", help="data, training, evaluation and pictures in one go",
                             usage="redsdf fit MESH --out MODEL [options] | redsdf fit urdf URDF_OR_NAME --out MODEL "
                                   "[options]")
    ft.add_argument("mesh", help="mesh file or demo name (table, human), or 'urdf' followed by a URDF or robot name")
    ft.add_argument("urdf", nargs="?", help=argparse.SUPPRESS)
    ft.add_argument("--out", required=True, help="model folder")
    ft.add_argument("--budget", default="default", choices=("tiny", "minute", "default", "hour"),
                    help="training steps, the same model on any machine: tiny (tests, seconds); minute (a rough "
                         "model, about a minute here); default (the shipped models' recipe, 20 to 30 minutes); hour")
    ft.add_argument("--train-minutes", type=float, help="train for this wall-clock time instead of the budget's "
                    "steps (epochs planned by this machine's speed)")
    ft.add_argument("--eval-configs", type=int, help="articulated bodies: held-out configurations evaluated")
    ft.add_argument("--kind", choices=("network", "links"), default="network",
                    help="articulated bodies: one network d(x, q) (the paper's), or one static network per rigid "
                         "group of links composed through the kinematics (per-link data and training; --points "
                         "and the training options apply to each group)")
    ft.add_argument("--smooth", type=float, metavar="METRES", help="with --kind links: the smooth minimum's k "
                    "(default 0: the exact minimum over links)")
    ft.add_argument("--max-area", type=float, metavar="M2", help="with --kind links: a rigid group with more "
                    "surface than this is served by several networks, each a cluster of its whole pieces (default "
                    "0.4; 0: one network per group); with --kind links --workers N trains N networks at a time")
    _add_urdf_options(ft)
    _add_data_options(ft)
    _add_train_options(ft)
    ft.set_defaults(run=cmd_fit)
    return parser


def main(argv: list[str] | None = None) -> int:
    import logging

    logging.basicConfig(format="redsdf: %(levelname)s: %(message)s", level=logging.WARNING)
    args = build_parser().parse_args(argv)
    try:
        args.run(args)
    except (RedsdfError, ValueError) as exc:
        print(f"redsdf: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("redsdf: interrupted; run the same command again to resume", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
