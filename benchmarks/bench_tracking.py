"""How closely pybullet's joints follow a commanded velocity: position targets alone, or with the velocity too.

    python benchmarks/bench_tracking.py

TIAGo++ in the shared-workspace scene; each controlled joint in turn is commanded at ``--speed`` for 0.5 s from
the start pose (targets q + qdot dt each control step, as the controllers send them), and its actual mean speed
over the last 0.3 s is divided by the command. ``BulletRobot.step(q_target)`` against ``step(q_target, qdot)`` and ``step_velocity(qdot)``.
"""

from __future__ import annotations

import argparse

import numpy as np

from redsdf.envs.hri import SharedWorkspaceEnv
from redsdf.motion import PickPlaceConfig, PickPlaceGenerator


def follow(env: SharedWorkspaceEnv, joint: int, speed: float, mode: str) -> float:
    env.robot.reset(env.start_q, env.held)
    qdot = np.zeros(len(env.joint_names))
    qdot[joint] = speed * (1 if env.start_q[joint] < (env.lower[joint] + env.upper[joint]) / 2 else -1)
    positions = []
    for _ in range(30):
        q = env.robot.q()
        target = q + qdot * env.config.dt
        if mode == "velocity control":
            env.robot.step_velocity(qdot)
        else:
            env.robot.step(target, qdot if mode == "position + velocity" else None)
        positions.append(env.robot.q()[joint])
    moved = (positions[-1] - positions[-19]) / (18 * env.config.dt)
    return float(moved / qdot[joint])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--speed", type=float, default=0.5, help="rad/s (m/s for the torso: a tenth of it)")
    args = parser.parse_args()
    env = SharedWorkspaceEnv()
    env.reset(0, PickPlaceGenerator(PickPlaceConfig(duration_s=1.0)).clip(0))
    modes = ("position targets alone", "position + velocity", "velocity control")
    print("| joint | " + " | ".join(modes) + " |")
    print("|---" * (len(modes) + 1) + "|")
    ratios = {mode: [] for mode in modes}
    for k, name in enumerate(env.joint_names):
        speed = args.speed / 10 if name.startswith("torso") else args.speed
        row = [follow(env, k, speed, mode) for mode in modes]
        for mode, value in zip(modes, row):
            ratios[mode].append(value)
        print(f"| {name} | " + " | ".join(f"{v:.2f}" for v in row) + " |")
    print("| median | " + " | ".join(f"{np.median(ratios[m]):.2f}" for m in modes) + " |")
    env.close()


if __name__ == "__main__":
    main()
