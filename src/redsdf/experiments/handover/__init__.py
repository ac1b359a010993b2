"""The handover of paper Fig. 1 through the whole perception loop, in simulation.

A person stands in front of TIAGo++ and holds out a hand (``motion.handover``). A simulated body tracker reports
the person's keypoints at 30 Hz (the true landmarks of the clip's pose, with noise, dropouts, latency and an
outage); the keypoint inverse kinematics turns each frame into the person's configuration and pose; the
robot-side loop (``control.loop``) poses the person's learned field from that estimate, queries it at 132 points
of interest (both arms) and feeds the controller, under a watchdog. The robot brings the object it holds to the
person's hand:

- *approach*: the hand goes to a point ``approach_gap`` short of the handover point while every point of interest
  keeps outside the ``keep_out`` level set of the person's field (20 cm, Fig. 1) plus ``estimate_margin``;
- *final approach*, once the hand is there and the person's hand has been still for ``still_s``: the gripper's
  points may come close (they keep only ``gripper_clearance``), the rest of the arm keeps ``final_keep_out``;
- *handed over* after ``hold_steps`` steps within ``success_radius`` of the handover point: the object passes to
  the person, and the hand *retreats* to the approach point under the full keep-out again.

Every step records, beside what the controller read, the true distances of the points of interest to the person
(the learned field and the exact mesh distance at the clip's true pose), the watchdog's state and each stage's
time.

The parts: ``scene`` (config, models, controllers), ``tracker`` (the simulated body tracker), ``episode`` (phases
and the loop), ``report`` (episodes in parallel, tables, pictures).
"""

from redsdf.experiments.handover.episode import PHASES, run_handover, summarise
from redsdf.experiments.handover.report import format_table, run_and_report, summarise_episodes
from redsdf.experiments.handover.scene import HandoverExperimentConfig, HandoverScene
from redsdf.experiments.handover.tracker import SimulatedTracker, TrackerConfig

__all__ = ["PHASES", "HandoverExperimentConfig", "HandoverScene", "SimulatedTracker", "TrackerConfig", "format_table",
           "run_and_report", "run_handover", "summarise", "summarise_episodes"]
