"""How closely pybullet's joints follow a commanded velocity: position targets alone, or with the velocity too.

    python benchmarks/bench_tracking.py

TIAGo++ in the shared-workspace scene; each controlled joint in turn is commanded at ``--speed`` for 0.5 s from
the start pose (targets q + qdot dt each control step, as the controllers send them), and its actual mean speed
over the last 0.3 s is divided by the command. ``BulletRobot.step(q_target)`` against ``step(q_target, qdot)``.
"""

from __future__ import annotations

import argparse

import numpy as np

from redsdf.envs.hri import SharedWorkspaceEnv
from redsdf.motion import PickPlaceConfig, PickPlaceGenerator


def follow(env: SharedWorkspaceEnv, joint: int, speed: float, with_velocity: bool) -> float:
    env.robot.reset(env.start_q, env.held)
    qdot = np.zeros(len(env.joint_names))
    qdot[joint] = speed * (1 if env.start_q[joint] < (env.lower[joint] + env.upper[joint]) / 2 else -1)
    positions = []
    for _ in range(30):
        q = env.robot.q()
        target = q + qdot * env.config.dt
        env.robot.step(target, qdot if with_velocity else None)
        positions.append(env.robot.q()[joint])
    moved = (positions[-1] - positions[-19]) / (18 * env.config.dt)
    return float(moved / qdot[joint])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--speed", type=float, default=0.5, help="rad/s (m/s for the torso: a tenth of it)")
    args = parser.parse_args()
    env = SharedWorkspaceEnv()
    env.reset(0, PickPlaceGenerator(PickPlaceConfig(duration_s=1.0)).clip(0))
    print("| joint | position targets alone | with the velocity |")
    print("|---|---|---|")
    ratios = {False: [], True: []}
    for k, name in enumerate(env.joint_names):
        speed = args.speed / 10 if name.startswith("torso") else args.speed
        row = [follow(env, k, speed, mode) for mode in (False, True)]
        for mode, value in zip((False, True), row):
            ratios[mode].append(value)
        print(f"| {name} | {row[0]:.2f} | {row[1]:.2f} |")
    print(f"| median | {np.median(ratios[False]):.2f} | {np.median(ratios[True]):.2f} |")
    env.close()


if __name__ == "__main__":
    main()
