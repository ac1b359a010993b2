"""The keypoint fit on people of other sizes and proportions, slow and fast, with and without its size estimate
and its convergence rule: keypoint error (mean, p95, max, mm) and the time per tracked frame.

    python benchmarks/bench_keypoint_fit.py --json runs/bench_keypoint_fit.json

The people are the default human (1.787 m) scaled to 1.6, 1.75 and 1.95 m, and at 1.75 m with other proportions
(thighs 8 % and shins 6 % longer, upper arms 6 % and forearms 8 % shorter, a 5 % larger head). Each is watched by
a perfect COCO-17 tracker at 30 Hz (``--noise`` adds Gaussian noise per axis): slowly, on held-out pick-and-place
clips (seeds 2000000 up, the default human's joint angles with the root's height scaled for the person, as the
environments play them), and fast, swinging the right arm with the hand at up to 5 m/s
(``tests/test_scaling.swinging_arms``). The fitter always starts from the default human at its own size. Errors
are between the fitted landmarks (at the fitter's size) and the true ones, over every frame and keypoint; the time
is the median (and p95) wall time of ``update`` over the frames after the first ``size_frames``, one torch thread,
and its median CPU time (the process's: on a shared machine the wall time also holds the waits for a core).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

PROPORTIONS = {"left_upperleg": 1.08, "right_upperleg": 1.08, "left_lowerleg": 1.06, "right_lowerleg": 1.06,
               "left_upperarm": 0.94, "right_upperarm": 0.94, "left_lowerarm": 0.92, "right_lowerarm": 0.92,
               "middle_head": 1.05}
PEOPLE = {"1.60 m": (1.6, None), "1.75 m": (1.75, None), "1.95 m": (1.95, None),
          "1.75 m, long legs, short arms": (1.75, PROPORTIONS)}


def configs() -> dict:
    from redsdf.perception.ik import KeypointFitConfig

    return {"first fitter (1 iteration, size fixed)": KeypointFitConfig.original(),
            "first fitter + size estimate": KeypointFitConfig.original(size="scale"),
            "converging, size fixed": KeypointFitConfig(size="fixed"),
            "converging + size estimate (default)": KeypointFitConfig(),
            "converging + per-segment size": KeypointFitConfig(size="segments")}


def motions(person, clips: int, frames: int) -> dict:
    """name -> (q (T, 36), root (T, 4, 4), times (T,)) of ``person``."""
    from test_scaling import swinging_arms

    from redsdf.envs.person import played_by
    from redsdf.motion.pick_place import PickPlaceGenerator

    generator = PickPlaceGenerator()
    slow = [played_by(generator.clip(2000000 + k), person) for k in range(clips)]
    q = np.concatenate([c.q[:frames] for c in slow]).astype(np.float64)
    root = np.concatenate([c.root[:frames] for c in slow]).astype(np.float64)
    # the clips one after the other, a second apart: each starts the fit cold again (restart_after_s)
    times = np.concatenate([k * (frames / 30.0 + 1.0) + np.arange(frames) / 30.0 for k in range(clips)])
    return {"slow (pick and place)": (q, root, times), "fast (hand at 5 m/s)": swinging_arms(person, 5.0, 4.0)}


def measure(human, person, motion, config, noise: float, seed: int) -> dict:
    from redsdf.perception.ik import BodyPoints, KeypointFitter
    from redsdf.perception.keypoints import FORMATS, landmarks_for

    names = FORMATS["coco17"]
    q, root, times = motion
    truth = BodyPoints.landmarks(person, landmarks_for(names, "coco17")).at(q, root)
    observed = truth + np.random.default_rng(seed).normal(0.0, noise, truth.shape)
    fitter = KeypointFitter(human, names, "coco17", config)
    fitted, milliseconds, cpu = np.empty_like(truth), [], []
    starts = [0] + [k for k in range(1, len(times)) if times[k] - times[k - 1] > config.restart_after_s]
    for k in range(len(times)):
        if k in starts:
            fitter.reset()  # another clip, perhaps another person: the size is estimated afresh
        start, start_cpu = time.perf_counter(), time.process_time()
        q_k, root_k, _ = fitter.update(observed[k], np.ones(len(names)), float(times[k]))
        if min(k - s for s in starts if s <= k) >= config.size_frames:
            milliseconds.append((time.perf_counter() - start) * 1e3)
            cpu.append((time.process_time() - start_cpu) * 1e3)
        fitted[k] = fitter.landmark_positions(q_k[None], root_k[None])[0]
    error = np.linalg.norm(fitted - truth, axis=2) * 1e3
    scale, _ = fitter.size
    return {"mean_mm": round(float(error.mean()), 1), "p95_mm": round(float(np.percentile(error, 95)), 1),
            "max_mm": round(float(error.max()), 1), "frame_ms_median": round(float(np.median(milliseconds)), 2),
            "frame_ms_p95": round(float(np.percentile(milliseconds, 95)), 2),
            "frame_cpu_ms_median": round(float(np.median(cpu)), 2),
            "scale": round(scale, 4), "true_scale": round(person.spec.scale, 4), "frames": int(len(times))}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--clips", type=int, default=2, help="held-out pick-and-place clips per person")
    parser.add_argument("--frames", type=int, default=150, help="frames of each (5 s at 30 Hz)")
    parser.add_argument("--noise", type=float, default=0.0, help="keypoint noise, metres per axis")
    parser.add_argument("--budget", type=float, help="KeypointFitConfig.frame_budget_s for the converging fits "
                        "(default: its own)")
    parser.add_argument("--people", nargs="+", choices=tuple(PEOPLE), default=tuple(PEOPLE))
    parser.add_argument("--json", help="write the results here too")
    args = parser.parse_args()
    torch.set_num_threads(1)
    from redsdf.geometry.articulated import load_articulated, load_human

    human = load_articulated("human")
    chosen = configs()
    if args.budget is not None:
        chosen = {k: replace(c, frame_budget_s=args.budget) for k, c in chosen.items()}
    results = {}
    print("| person | motion | " + " | ".join(chosen) + " |")
    print("|---|---|" + "---|" * len(chosen))
    for label in args.people:
        person = load_human(*PEOPLE[label])
        for motion_name, motion in motions(person, args.clips, args.frames).items():
            row = {name: measure(human, person, motion, config, args.noise, seed=7) for name, config in chosen.items()}
            results[f"{label} / {motion_name}"] = row
            print(f"| {label} | {motion_name} | " + " | ".join(
                f"{r['mean_mm']} / {r['p95_mm']} / {r['max_mm']} ({r['frame_ms_median']}, cpu {r['frame_cpu_ms_median']} ms)"
                for r in row.values())
                  + " |", flush=True)
    if args.json:
        from redsdf.atomic import write_text

        write_text(args.json, json.dumps({"noise_m": args.noise, "results": results}, indent=1))


if __name__ == "__main__":
    main()
