"""The methods of paper Table I (top): whole-body controllers of TIAGo++, each a distance model with its
repulsion preset.

A method name is ``<distance>-<preset>`` (``redsdf-task``, ``spheres-cautious``) or ``none``:
- ``redsdf``: the learned self-collision model (body + left arm, paper III-B), one network d(x, q). The right
  arm's points query it at the left arm's joints; the left arm's query its mirror through y = 0 at the right
  arm's joints.
- ``perlink``: the same, by the per-link field (a network per group of links, posed by the exact kinematics).
- ``spheres``: the paper's 30 spheres in three groups (body 18, each arm 6), fitted to cover the links' surfaces
  tightly, no two groups overlapping at the start pose (``model.spheres``); each arm sphere keeps away from the
  body group and from the other arm's group, the repulsion applied at its centre (IV-B).
- ``authorspheres``: the same with the authors' sphere radii (field notes), for reference: they cover about half
  of each arm's surface.
- ``exact``: the exact mesh distance of each arm's points to body + other arm (not mirrored): what a learned
  field could at best give, at the cost of the meshes.
- ``none``: the PID alone.

A learned distance's method (redsdf, perlink) may end in ``+margin`` (``perlink-task+margin``): its queries are
conservative, the model's measured safety margin subtracted (``Obstacle.conservative``). Any method may end in ``+implicit``: the
pushes' step is taken implicitly (``Controller.implicit``); in ``+antiwindup`` each hand's PID integral is held
while the pushes drive that hand back (``Controller.hold_integral``). Beside a person (``experiments.hri``) a
method may end in ``+speed``: the person is kept at a protective separation distance that grows with its speed
(``control.separation``); and in ``+parts``: each part of the person's field pushes on its own
(``Obstacle.by_part``).
"""

from __future__ import annotations

import re
from dataclasses import asdict, dataclass, replace
from typing import Callable

import numpy as np

from redsdf.control.apf import Controller, Obstacle, PIDConfig, RepulsionConfig
from redsdf.control.poi import PointKinematics, PointsOfInterest, on_links
from redsdf.envs.wbc import HANDS, JOINTS
from redsdf.model.field import Field

DISTANCES = ("redsdf", "perlink", "spheres", "authorspheres", "exact")
LEARNED = ("redsdf", "perlink")  # the distances a network gives, each with its measured safety margin
# Repulsion presets per distance model, (kappa m, v_bar m/s). "task" favours reaching, "cautious" keeps away.
# Chosen by benchmarks/tune_wbc.py on seeds from 100000 (the evaluation uses seeds 0 and up; 30 episodes per
# per-link setting, 6 per other) with `choose_presets`, for velocity control, contacts at any depth, the fitted
# spheres and the simulation's convex pieces (commit cc294b7): "task" the most successful setting, "cautious" the
# most successful of the fewest collisions among the settings that repel at least as strongly, both among the
# settings that push at contact at least as fast as the PID's cap (2 m/s): a push of 0.8 m/s let a hand that the
# PID drives at its cap, or that its integral winds up against the push, into the other hand or the body
# (docs/wbc_tuning.md). The exact distance takes the per-link field's presets (both near-exact), the authors'
# spheres the fitted spheres'.
TASK_PERLINK, CAUTIOUS_PERLINK = RepulsionConfig(kappa=0.05, v_bar=2.0), RepulsionConfig(kappa=0.08, v_bar=2.0)
TASK_SPHERES, CAUTIOUS_SPHERES = RepulsionConfig(kappa=0.05, v_bar=2.0), RepulsionConfig(kappa=0.1, v_bar=2.0)
PRESETS: dict[str, dict[str, RepulsionConfig]] = {
    "redsdf": {"task": RepulsionConfig(kappa=0.08, v_bar=2.0), "cautious": RepulsionConfig(kappa=0.12, v_bar=2.0)},
    "perlink": {"task": TASK_PERLINK, "cautious": CAUTIOUS_PERLINK},
    "spheres": {"task": TASK_SPHERES, "cautious": CAUTIOUS_SPHERES},
    "authorspheres": {"task": TASK_SPHERES, "cautious": CAUTIOUS_SPHERES},
    "exact": {"task": TASK_PERLINK, "cautious": CAUTIOUS_PERLINK},
}
METHODS = ("none",) + tuple(f"{d}-{p}" for p in ("task", "cautious") for d in DISTANCES)
TABLE_METHODS = ("none", "spheres-task", "redsdf-task", "perlink-task", "spheres-cautious", "redsdf-cautious",
                 "perlink-cautious")  # the paper's order, each preset with both kinds of learned field


@dataclass
class PoIConfig:
    """Points of interest on each arm (paper IV-B: 66 per arm)."""

    per_arm: int = 66
    links: tuple[str, ...] = ("arm_{side}_[2-6]_link", "arm_{side}_tool_link", "wrist_{side}_ft*_link",
                              "hand_{side}_palm_link")  # every arm link but the first, which sits on the torso
    seed: int = 0


@dataclass(frozen=True)
class CommandShaping:
    """How a controller shapes its command, the same for every method of a run: how a point's pushes
    combine (``Controller.combine``), the push's profile over distance (``RepulsionConfig.profile``) and per-joint
    bounds on the command's change, rad/s^2 and rad/s^3 (None: unbounded)."""

    combine: str = "mean"  # eq. 7
    profile: str = "linear"  # eq. 6
    max_acceleration: float | None = None
    max_jerk: float | None = None

    def __post_init__(self) -> None:
        from redsdf.control.apf import COMBINATIONS, PROFILES

        if self.combine not in COMBINATIONS:
            raise ValueError(f"combine must be one of {', '.join(COMBINATIONS)}, got '{self.combine}'")
        if self.profile not in PROFILES:
            raise ValueError(f"profile must be one of {', '.join(PROFILES)}, got '{self.profile}'")


OPTIONS = {  # what a method name may end in, "+option" each
    "margin": "the learned field queried conservatively, its safety margin subtracted (Obstacle.conservative)",
    "speed": "a moving person kept at a protective separation distance by its speed (control.separation)",
    "implicit": "the pushes' step taken implicitly, so that many points pushed at once do not oscillate "
                "(Controller.implicit)",
    "antiwindup": "each hand's PID integral held while the pushes drive that hand back, so that it cannot wind up "
                  "past the push and press the hand into an obstacle (Controller.hold_integral)",
    "parts": "the person pushes by part: each of its field's parts (links, hand spheres) within kappa pushes along "
             "its own gradient and the pushes add up, so that the push turns smoothly between two of them "
             "(Obstacle.by_part)",
}


def split_options(method: str) -> tuple[str, frozenset[str]]:
    """(the method without its options, its options): ``redsdf-cautious+margin+speed`` -> ("redsdf-cautious",
    {"margin", "speed"}); ValueError for an unknown option, or a margin asked of a method without a learned field."""
    base, *options = method.split("+")
    unknown = [o for o in options if o not in OPTIONS]
    if unknown:
        raise ValueError(f"'{method}': unknown option '+{unknown[0]}'; options are "
                         f"{', '.join('+' + o for o in OPTIONS)}")
    if "margin" in options and re.split("[-:]", base)[0] not in LEARNED:  # DISTANCE-PRESET or DISTANCE:KAPPA:V_BAR
        raise ValueError(f"'{method}': only a learned field ({', '.join(LEARNED)}) has a safety margin to query by")
    return base, frozenset(options)


def parse_method(method: str, presets: dict[str, dict[str, RepulsionConfig]] | None = None
                 ) -> tuple[str, RepulsionConfig | None]:
    """(distance model, repulsion) of a method name, ``none`` or ``<distance>-<preset>`` of ``presets`` (default:
    whole-body control's); ValueError listing the names for an unknown one. A name may also be
    ``<distance>:<kappa>:<v_bar>`` for a setting of one's own (tuning)."""
    presets = PRESETS if presets is None else presets
    method = split_options(method)[0]
    if method == "none":
        return "none", None
    if ":" in method:
        distance, kappa, v_bar = method.split(":")
        if distance in presets:
            return distance, RepulsionConfig(kappa=float(kappa), v_bar=float(v_bar))
    distance, _, preset = method.partition("-")
    if distance in presets and preset in presets[distance]:
        return distance, presets[distance][preset]
    names = ("none",) + tuple(f"{d}-{p}" for d in presets for p in presets[d])
    raise ValueError(f"unknown method '{method}'; methods are {', '.join(names)}, or DISTANCE:KAPPA:V_BAR with "
                     f"DISTANCE one of {', '.join(presets)}")


def resolved_methods(methods, parse: Callable = parse_method) -> dict[str, dict]:
    """Each method's distance model, repulsion (kappa m, v_bar m/s) and conservative query as ``parse`` resolves
    it: what a run folder keeps, so that a preset changed later cannot mix with its episodes."""
    resolved = {}
    for method in methods:
        distance, repulsion = parse(method)
        options = split_options(method)[1]
        resolved[method] = {"distance": distance, "repulsion": None if repulsion is None else asdict(repulsion),
                            "conservative": "margin" in options, "speed_aware": "speed" in options,
                            "implicit": "implicit" in options, "antiwindup": "antiwindup" in options,
                            **({"by_part": True} if "parts" in options else {})}  # a key only where set, so that
        # the folders of methods resolved before it existed still match
    return resolved


class WholeBodyControllers:
    """Builds the controller of any method for TIAGo++, sharing the robot, its points and the loaded models."""

    def __init__(self, body, dt: float, poi: PoIConfig | None = None, pid: PIDConfig | None = None,
                 model: "str | Field" = "tiago-self", links_model: "str | Field" = "tiago-self-links",
                 start: np.ndarray | None = None, shaping: CommandShaping | None = None):
        self.body, self.dt, self.poi, self.pid = body, dt, poi or PoIConfig(), pid
        self.shaping = shaping or CommandShaping()
        self.models = {"redsdf": model, "perlink": links_model}
        self.start = body.default_q if start is None else np.asarray(start)  # (body dof,) where spheres are fitted
        chain = body.chain.restricted(list(body.link_names), JOINTS)
        self.lower, self.upper, self.max_speed = chain.lower, chain.upper, chain.velocity
        self.hand_points = {}
        for side in HANDS:
            link, offset = body.frame_offset(f"hand_{side}_grasping_frame")
            self.hand_points[f"{side}_hand"] = PointsOfInterest((link,), offset[None])
        self.arm_points = {f"{side}_arm": on_links(body, tuple(p.format(side=side) for p in self.poi.links),
                                                  self.poi.per_arm, seed=self.poi.seed) for side in HANDS}
        self._obstacles: dict[str, tuple[dict, list[Obstacle]]] = {}
        self.arm_kinematics = PointKinematics(body.chain, JOINTS, self.arm_points)  # both arms' points, for pictures

    def controller(self, method: str) -> Controller:
        distance, repulsion = parse_method(method)
        groups, obstacles = self._obstacles_for(distance)
        options = split_options(method)[1]
        if options & {"speed", "parts"}:
            raise ValueError(f"'{method}': whole-body control has no person to keep a speed-aware separation from "
                             f"or to push by part")
        if "margin" in options:
            obstacles = [replace(o, conservative=True) for o in obstacles]
        kinematics = PointKinematics(self.body.chain, JOINTS, {**self.hand_points, **groups})
        shaping = self.shaping
        if repulsion is not None:
            repulsion = replace(repulsion, profile=shaping.profile)
        return Controller(kinematics, {side: f"{side}_hand" for side in HANDS}, obstacles, self.lower, self.upper,
                          self.max_speed, repulsion=repulsion, pid=self.pid, dt=self.dt, combine=shaping.combine,
                          max_acceleration=shaping.max_acceleration, max_jerk=shaping.max_jerk,
                          implicit="implicit" in options, hold_integral="antiwindup" in options)

    def _obstacles_for(self, distance: str) -> tuple[dict, list[Obstacle]]:
        if distance not in self._obstacles:
            build = {"none": lambda: ({}, []), "redsdf": lambda: self._learned("redsdf"),
                     "perlink": lambda: self._learned("perlink"), "spheres": lambda: self._spheres("fitted"),
                     "authorspheres": lambda: self._spheres("authors"), "exact": self._exact}[distance]
            self._obstacles[distance] = build()
        return self._obstacles[distance]

    @staticmethod
    def _arm_joints(side: str) -> tuple[str, ...]:
        return ("torso_lift_joint",) + tuple(f"arm_{side}_{k}_joint" for k in range(1, 8))

    def _learned(self, distance: str) -> tuple[dict, list[Obstacle]]:
        import redsdf
        from redsdf.model.field import MirroredField

        name = self.models[distance]
        model = name if isinstance(name, Field) else redsdf.load(name)  # body + left arm
        if tuple(model.joint_names) != self._arm_joints("left"):
            raise ValueError(f"model '{name}' is not a TIAGo++ self-collision model (body + left arm): its "
                             f"joints are {', '.join(model.joint_names)}")
        return self.arm_points, [
            Obstacle("body + left arm", model, "right_arm", self._arm_joints("left")),
            Obstacle("body + right arm (mirror)", MirroredField(model), "left_arm", self._arm_joints("right"))]

    def _exact(self) -> tuple[dict, list[Obstacle]]:
        from redsdf.geometry.articulated import load_articulated
        from redsdf.model.field import ExactField

        obstacles = []
        for side, other in (("right", "left"), ("left", "right")):
            rest = load_articulated("tiago", name=f"tiago-{other}", exclude=(f"arm_{side}_1_link",),
                                    joints=self._arm_joints(other))
            obstacles.append(Obstacle(f"body + {other} arm", ExactField(rest), f"{side}_arm", self._arm_joints(other)))
        return self.arm_points, obstacles

    def _spheres(self, layout: str) -> tuple[dict, list[Obstacle]]:
        from redsdf.model.spheres import tiago_sphere_groups

        spheres = tiago_sphere_groups(self.body, layout=layout, start=self.start)
        groups, obstacles = {}, []
        head = {n: 0.0 for n in self.body.joint_names if n not in JOINTS}
        for side, other in (("right", "left"), ("left", "right")):
            arm = spheres[side]
            groups[f"{side}_spheres"] = PointsOfInterest(tuple(arm.sphere_links), arm.centres.numpy())
            for name in ("body", other):
                obstacles.append(Obstacle(f"{name} spheres", spheres[name], f"{side}_spheres",
                                          tuple(self.body.joint_names), held=head, clearance=arm.radii.numpy()))
        return groups, obstacles


def arm_points_world(controllers: WholeBodyControllers, q: np.ndarray) -> np.ndarray:
    """(132, 3) metres: both arms' points of interest at q (15,), for pictures."""
    return np.concatenate([p[0].numpy() for p in controllers.arm_kinematics(q).values()])


PERSON_LINKS = "human-links"  # the shipped per-link person: it answers within the URDF's limits


def person_field(name: str, fallback: str = PERSON_LINKS) -> Field:
    """The person's field ``name`` as a controller asks it (loaded, a shipped name or a folder). A network
    conditioned on q (one d(x, q)) refuses poses outside the range it was trained on, which inside a controller
    would stop the robot; it comes wrapped so that the per-link field ``fallback`` of the same body answers those
    (``WithFallback``, which counts them). A per-link field needs nothing: it accepts the body's own limits."""
    import redsdf
    from redsdf.model.fallback import WithFallback
    from redsdf.model.links import LinkField

    model = redsdf.load(name)
    if isinstance(model, LinkField) or model.joint_limits is None:
        return model
    return WithFallback(model, redsdf.load(fallback))


def fallbacks(field: Field) -> int:
    """Queries so far that a person's field (``person_field``) answered by its per-link fallback, seen through
    fields that wrap another as ``.field`` (a mirror, a scaled person); 0 for any other field."""
    from redsdf.model.fallback import WithFallback

    while not isinstance(field, WithFallback) and isinstance(getattr(field, "field", None), Field):
        field = field.field
    return field.fallbacks if isinstance(field, WithFallback) else 0
