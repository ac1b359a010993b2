"""How well and how fast a tracked person becomes the pose the robot's field is asked at (issue 13).

    python benchmarks/bench_perception.py --json runs/bench_perception.json

1. Keypoint fits, per format, on frames of held-out pick-and-place clips (seeds 2000000 up, which no model saw):
   every 30th frame from a cold start with exact keypoints, and every frame tracked at 30 Hz with 2 cm noise per
   axis and 20 % of the keypoints missing. Errors are to the true positions of all the format's keypoints
   (missing ones too), and the mean distance of 32 surface points per link to their true place (the body's pose
   error). One torch thread; the warm update's time is the median over the tracked frames.
2. The depth-cloud refinement on the learned field (``human-motion-links``), started from the noisy keypoint
   fit of single frames: one depth camera 1.6 m in front of the person (100 x 100 pixels, 3 mm depth noise)
   seeing the person, the floor and a box beside them.
3. The robot-side loop in the handover scene (``redsdf handover``'s first episode, without the outage): each
   stage's median and 95th percentile over the episode's control steps, one thread.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import torch


def keypoint_fits(human, clips, frames_per_clip: int, warm_iterations: int | None = None) -> dict:
    from dataclasses import replace

    from redsdf.perception.ik import BodyPoints, KeypointFitConfig, KeypointFitter, pose_error
    from redsdf.perception.keypoints import FORMATS, Keypoints

    surface = BodyPoints.surface(human, per_link=32)
    config = KeypointFitConfig()
    if warm_iterations is not None:
        config = replace(config, warm_iterations=warm_iterations, converge=False)  # exactly that many
    results = {}
    for fmt, names in FORMATS.items():
        fitter = KeypointFitter(human, names, fmt, config)
        cold, tracked, cold_pose, tracked_pose, update_ms = [], [], [], [], []
        for k, clip in enumerate(clips):
            q, root = clip.q[:frames_per_clip].astype(np.float64), clip.root[:frames_per_clip].astype(np.float64)
            truth = fitter.landmark_positions(q, root)
            some = slice(0, None, 30)
            q_fit, root_fit, _ = fitter.fit(truth[some])
            cold.append(np.linalg.norm(fitter.landmark_positions(q_fit, root_fit) - truth[some], axis=2))
            cold_pose.append(pose_error(human, q_fit, root_fit, q[some], root[some], surface))
            rng = np.random.default_rng([k, 13])
            seen = rng.random(truth.shape[:2]) >= 0.2
            observed = np.where(seen[..., None], truth + rng.normal(0.0, 0.02, truth.shape), np.nan)
            keypoints = Keypoints(names, observed, seen.astype(float), np.arange(len(q)) / clip.fps)
            fitter.reset()
            q_track, root_track = np.empty_like(q), np.empty((len(q), 4, 4))
            for f in range(len(q)):
                start = time.perf_counter()
                q_track[f], root_track[f], _ = fitter.update(keypoints.positions[f], keypoints.confidence[f],
                                                             float(keypoints.timestamps[f]))
                if f:
                    update_ms.append((time.perf_counter() - start) * 1e3)
            tracked.append(np.linalg.norm(fitter.landmark_positions(q_track, root_track) - truth, axis=2))
            tracked_pose.append(pose_error(human, q_track, root_track, q, root, surface))
        cold, tracked = np.concatenate(cold), np.concatenate(tracked)
        results[fmt] = {"keypoints": len(names), "cold_frames": int(len(cold)), "tracked_frames": int(len(tracked)),
                        "clean_cold_mean_mm": round(1e3 * float(cold.mean()), 2),
                        "clean_cold_p95_mm": round(1e3 * float(np.percentile(cold, 95)), 2),
                        "clean_cold_pose_mm": round(1e3 * float(np.concatenate(cold_pose).mean()), 2),
                        "noisy_tracked_mean_mm": round(1e3 * float(tracked.mean()), 2),
                        "noisy_tracked_p95_mm": round(1e3 * float(np.percentile(tracked, 95)), 2),
                        "noisy_tracked_pose_mm": round(1e3 * float(np.concatenate(tracked_pose).mean()), 2),
                        "warm_update_ms": round(float(np.median(update_ms)), 2)}
    return results


def refinements(human, clips, count: int) -> dict:
    import redsdf
    from redsdf.perception.ik import BodyPoints, KeypointFitter, pose_error
    from redsdf.perception.keypoints import FORMATS
    from redsdf.perception.refine import refine_on_cloud, synthetic_cloud

    field = redsdf.load("human-motion-links").with_limits(human.limits)
    fitter = KeypointFitter(human, FORMATS["coco17"], "coco17")
    surface = BodyPoints.surface(human, per_link=32)
    rng = np.random.default_rng(5)
    before, after, seconds, points = [], [], [], []
    for k in range(count):
        clip = clips[k % len(clips)]
        frame = int(rng.integers(clip.frames))
        q, root = clip.q[frame].astype(np.float64), clip.root[frame].astype(np.float64)
        truth = fitter.landmark_positions(q[None], root[None])
        q_kp, root_kp, _ = fitter.fit(truth + rng.normal(0.0, 0.02, truth.shape))
        cloud = synthetic_cloud(human, q, root, seed=k)
        start = time.perf_counter()
        fit = refine_on_cloud(field, cloud, q_kp[0], root_kp[0])
        seconds.append(time.perf_counter() - start)
        points.append(len(cloud))
        before.append(pose_error(human, q_kp, root_kp, q[None], root[None], surface)[0])
        after.append(pose_error(human, fit.q[None], fit.root[None], q[None], root[None], surface)[0])
    return {"frames": count, "cloud_points_median": int(np.median(points)),
            "keypoint_pose_mm": round(1e3 * float(np.mean(before)), 2),
            "refined_pose_mm": round(1e3 * float(np.mean(after)), 2),
            "lowered_in": int(np.sum(np.array(after) < np.array(before))),
            "seconds_median": round(float(np.median(seconds)), 3)}


def loop_latency() -> dict:
    from redsdf.experiments.handover import HandoverExperimentConfig, TrackerConfig, run_handover

    config = HandoverExperimentConfig(tracker=TrackerConfig(outage=None))
    record = run_handover(config, config.seed)
    return {"timing_ms": record["timing_ms"], "points_of_interest": record["points_of_interest"],
            "handed_over_s": record["handed_over_s"]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--clips", type=int, default=5, help="held-out pick-and-place clips (seeds 2000000 up)")
    parser.add_argument("--frames", type=int, default=300, help="frames tracked per clip (10 s at 30 Hz)")
    parser.add_argument("--refinements", type=int, default=10, help="single frames refined on a depth cloud")
    parser.add_argument("--warm-iterations", type=int, help="Levenberg-Marquardt iterations per tracked frame "
                        "instead of iterating each until it converges (KeypointFitConfig's default)")
    parser.add_argument("--parts", nargs="+", default=["fits", "refinement", "loop"],
                        choices=("fits", "refinement", "loop"), help="which measurements to run")
    parser.add_argument("--json", help="write the results here too")
    args = parser.parse_args()
    torch.set_num_threads(1)
    from redsdf.geometry.articulated import load_articulated
    from redsdf.motion.pick_place import PickPlaceGenerator

    human = load_articulated("human")
    generator = PickPlaceGenerator(body=human)
    clips = [generator.clip(2000000 + k) for k in range(args.clips)]
    results = {}
    if "fits" in args.parts:
        results["fits"] = keypoint_fits(human, clips, args.frames, args.warm_iterations)
        print("| format | keypoints | clean, cold: mean / p95 (mm) | pose (mm) | 2 cm noise, 20 % missing, tracked: "
              "mean / p95 (mm) | pose (mm) | warm update (ms) |")
        print("|---|---|---|---|---|---|---|")
        for fmt, r in results["fits"].items():
            print(f"| {fmt} | {r['keypoints']} | {r['clean_cold_mean_mm']} / {r['clean_cold_p95_mm']} | "
                  f"{r['clean_cold_pose_mm']} | {r['noisy_tracked_mean_mm']} / {r['noisy_tracked_p95_mm']} | "
                  f"{r['noisy_tracked_pose_mm']} | {r['warm_update_ms']} |")
    if "refinement" in args.parts:
        r = results["refinement"] = refinements(human, clips, args.refinements)
        print(f"\nrefinement on {r['frames']} frames ({r['cloud_points_median']} points each): pose error "
              f"{r['keypoint_pose_mm']} mm (keypoints) -> {r['refined_pose_mm']} mm, lower in {r['lowered_in']}; "
              f"{r['seconds_median']} s per frame")
    if "loop" in args.parts:
        results["loop"] = loop_latency()
        print("\n| stage | median (ms) | p95 (ms) |\n|---|---|---|")
        for stage, values in results["loop"]["timing_ms"].items():
            print(f"| {stage} | {values['median']} | {values['p95']} |")
    if args.json:
        from redsdf.atomic import write_text

        write_text(args.json, json.dumps(results, indent=1))


if __name__ == "__main__":
    main()
