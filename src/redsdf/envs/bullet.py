"""A robot in a headless pybullet simulation: position-controlled joints and contacts on its collision meshes.

The robot is the URDF of an ArticulatedBody, as the body sees it: excluded subtrees removed, and every subtree
the body folds into a convex hull (TIAGo++'s fingers) replaced by that hull, fixed to its link, for collision
and drawing. pybullet holds at most 128 links, and TIAGo++ has 129 with its fingers.
"""

from __future__ import annotations

import hashlib
import weakref
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from redsdf.atomic import atomic_path, write_text
from redsdf.errors import InputError
from redsdf.geometry.articulated import ArticulatedBody
from redsdf.geometry.bodies import resolve_package_uri
from redsdf.geometry.urdf import resolve_urdf

CACHE = Path.home() / ".cache" / "redsdf" / "bullet"  # URDFs and hull meshes written for pybullet
# The 1 mm rule of the earlier tables: an option (ControlLoopConfig.contact_depth) and a second count, the
# experiments running each episode on past shallower contacts to the first deeper one
CONTACT_DEPTH = 0.001  # metres
DRIVES = ("velocity", "position+velocity", "position")  # how ``BulletRobot.drive`` makes the joints follow


def bullet_urdf(body: ArticulatedBody, collision: str = "visual", cache: Path = CACHE) -> Path:
    """A URDF of ``body`` that pybullet loads: what the body removed is removed, its hulls added to their link,
    mesh paths made absolute. Written once per body and collision model, atomically.

    ``collision`` chooses what the simulation collides: "visual", the body's own link meshes (the ones every
    distance model of this project is built from), split into convex pieces (``convex_pieces``), since
    pybullet collides moving links as convex shapes; or "urdf", the URDF's collision elements (for TIAGo++ PAL's
    coarser collision meshes, outside the visual ones, most at the shoulders).
    """
    if collision not in ("visual", "urdf"):
        raise InputError(f"collision must be 'visual' or 'urdf', got '{collision}'")
    source = resolve_urdf(body.spec.urdf)
    folder = cache / f"{body.name}-{body.fingerprint}"
    path = folder / f"robot-{collision}-{PIECES_TAG}.urdf"
    if path.is_file():
        return path
    folder.mkdir(parents=True, exist_ok=True)
    tree = ET.parse(source)
    root = tree.getroot()
    keep = set(body.chain.link_names) | set(body.link_names)
    keep |= _links_without_geometry_between(root, keep)
    for element in list(root):
        if element.tag == "link" and element.get("name") not in keep:
            root.remove(element)
        elif element.tag == "joint" and element.find("child").get("link") not in keep:
            root.remove(element)
    for mesh in root.iter("mesh"):
        mesh.set("filename", resolve_package_uri(mesh.get("filename"), source.parent))
    links = {e.get("name"): e for e in root.findall("link")}
    for link, hull in body.hull_meshes.items():
        _add_mesh(links[link], "visual", _export(hull, folder / f"{link}_hull.obj"))
        if collision == "urdf":
            _add_mesh(links[link], "collision", _export(hull, folder / f"{link}_hull.obj"))
    if collision == "visual":
        for name, element in links.items():
            for old in element.findall("collision"):
                element.remove(old)
            if name in body.link_names:
                parts = body.links[body.link_names.index(name)].parts
                _add_mesh(element, "collision", _convex_pieces(parts, pieces_file(body, name, cache), cache))
    write_text(path, ET.tostring(root, encoding="unicode"))
    return path


def _export(mesh, file: Path) -> Path:
    with atomic_path(file) as tmp:
        mesh.export(str(tmp), file_type="obj")
    return file


def _add_mesh(link: ET.Element, tag: str, file: Path) -> None:
    shape = ET.SubElement(link, tag)
    ET.SubElement(ET.SubElement(shape, "geometry"), "mesh", filename=str(file))


# How a link is split into the convex pieces pybullet collides (it collides moving links as convex shapes only).
# pybullet's own V-HACD gave every TIAGo++ link one piece, its whole convex hull (its error estimate at any
# affordable voxel resolution exceeds the links' concavity), up to 69 mm outside the torso's mesh and 19 mm outside
# arm link 5's fork, where the tool link then "touched" it. CoACD (Wei et al., SIGGRAPH 2022) cuts each closed part
# of a link by its concavity; the parts are closed meshes already (``geometry.bodies``), so its remeshing is off.
# Measured per link by benchmarks/collision_pieces.py (docs/control.md).
PIECES = {"threshold": 0.03, "preprocess_mode": "off", "mcts_iterations": 40, "mcts_max_depth": 2,
          "resolution": 1000, "seed": 0}
PIECES_TAG = "coacd-1"  # in the cached files' names: change it with PIECES, so that no old pieces are reused
HULL_TOLERANCE = 0.004  # metres: a part whose convex hull is this close to it is kept as one piece (CoACD cut
# TIAGo++'s 3.8 mm antennas into 142 pieces in 34 s each)


def convex_pieces(parts, cache: Path = CACHE) -> list:
    """A link's closed parts (trimesh.Trimesh each, metres) as convex pieces (trimesh.Trimesh each): per part its
    convex hull where that stands within ``HULL_TOLERANCE`` of it, else CoACD's pieces with ``PIECES`` (or the hull
    still, where CoACD's stand out more). Each part's pieces are cached under ``cache`` by the part's content, so
    that the bodies sharing a mesh (TIAGo++ in every task) split it once."""
    pieces = []
    for part in parts:
        if len(part.faces) < 4:  # a stray facet of the source mesh: no volume to collide
            continue
        key = hashlib.sha256(np.ascontiguousarray(part.vertices, dtype=np.float64).tobytes()
                             + np.ascontiguousarray(part.faces, dtype=np.int64).tobytes()).hexdigest()[:20]
        file = cache / "pieces" / f"{key}-{PIECES_TAG}.obj"
        if not file.is_file():
            file.parent.mkdir(parents=True, exist_ok=True)
            _write_pieces(_part_pieces(part), file)
        pieces += read_pieces(file)
    return pieces


def _part_pieces(part) -> list:
    import coacd
    import trimesh

    hull = [part.convex_hull]
    hull_excess = surface_excess([part], hull).max()
    if hull_excess <= HULL_TOLERANCE:
        return hull
    coacd.set_log_level("error")
    split = [trimesh.Trimesh(v, f) for v, f in
             coacd.run_coacd(coacd.Mesh(np.asarray(part.vertices), np.asarray(part.faces)), **PIECES)]
    return split if surface_excess([part], split).max() < hull_excess else hull


def surface_excess(parts, pieces: list, samples: int = 2000) -> np.ndarray:
    """(samples * len(pieces),) metres: the signed distance to the union of the closed meshes ``parts`` of points
    sampled on the pieces' surfaces (positive outside: how far a piece stands out of the link)."""
    import trimesh

    from redsdf.geometry.bodies import Body
    from redsdf.geometry.exact import ExactDistance

    points = np.vstack([trimesh.sample.sample_surface(p, samples, seed=0)[0] for p in pieces])
    return ExactDistance(Body("link", tuple(parts)))(points)[0]


def _convex_pieces(parts, file: Path, cache: Path) -> Path:
    """The ``convex_pieces`` of a link's parts as one OBJ (``_write_pieces``), written once."""
    if not file.is_file():
        _write_pieces(convex_pieces(parts, cache), file)
    return file


def _write_pieces(pieces: list, file: Path) -> None:
    """Convex pieces as one OBJ of several objects (pybullet makes a compound shape of them), atomically."""
    import trimesh

    scene = trimesh.Scene({f"convex_{k}": piece for k, piece in enumerate(pieces)})
    with atomic_path(file) as tmp:
        scene.export(str(tmp), file_type="obj")


def pieces_file(body: ArticulatedBody, link: str, cache: Path = CACHE) -> Path:
    """Where the simulation keeps ``link``'s convex pieces (``bullet_urdf`` and ``PosedBody`` write them)."""
    return cache / f"{body.name}-{body.fingerprint}" / f"{link}_{PIECES_TAG}.obj"


def read_pieces(file: Path) -> list:
    """The convex pieces (trimesh.Trimesh each) of a pieces file."""
    import trimesh

    loaded = trimesh.load(str(file), force="scene", process=False, split_objects=True, group_material=False)
    return [g for g in loaded.geometry.values() if len(g.vertices) >= 4]


def _links_without_geometry_between(root: ET.Element, kept: set[str]) -> set[str]:
    """Links on the way from the root to a kept link (frames such as base_footprint), so the tree stays whole."""
    parent = {j.find("child").get("link"): j.find("parent").get("link") for j in root.findall("joint")}
    between = set()
    for link in kept:
        while link in parent and parent[link] not in kept | between:
            link = parent[link]
            between.add(link)
    return between


@dataclass
class ControlLoopConfig:
    """The loop every task runs: control rate, episode length, physics steps per control step (paper IV-B)."""

    control_hz: float = 60.0  # IV-B
    episode_s: float = 30.0  # IV-B
    substeps: int = 4  # physics steps per control step (authors: 240 Hz)
    collision: str = "visual"  # what collides in the simulation: the link meshes every distance model is built
    # from ("visual", their convex pieces: convex_pieces) or the URDF's collision meshes ("urdf"; PAL's, coarser)
    contact_depth: float = 0.0  # metres: overlaps deeper than this are contacts; 0, strict: any overlap in any
    # physics sub-step; CONTACT_DEPTH, 1 mm, the rule of the earlier tables
    drive: str = "velocity"  # how the motors follow the command: pybullet's velocity control (the joints move at
    # the command, 1.00 of it), "position+velocity" (position targets with the velocity: 1.2 times it) or
    # "position" (position targets alone: 0.34 of it); measured by benchmarks/bench_tracking.py

    def __post_init__(self) -> None:
        if self.control_hz <= 0 or self.episode_s <= 0 or self.substeps < 1:
            raise ValueError(f"need positive control_hz, episode_s and substeps, got {self.control_hz}, "
                             f"{self.episode_s}, {self.substeps}")
        if self.contact_depth < 0:
            raise ValueError(f"contact_depth must be at least 0 m, got {self.contact_depth}")
        if self.drive not in DRIVES:
            raise ValueError(f"drive must be one of {', '.join(DRIVES)}, got '{self.drive}'")

    @property
    def dt(self) -> float:
        return 1.0 / self.control_hz

    @property
    def steps(self) -> int:
        return int(round(self.episode_s * self.control_hz))


@dataclass(frozen=True)
class Contact:
    """Two links of the simulation interpenetrating: ``depth`` metres (positive), the deepest over the control
    step's physics sub-steps, and ``substep``, the first sub-step (0-based) in which they overlapped.

    Where the overlap began: ``point`` (3,) world on the robot's link a and ``other_point`` (3,) on link b,
    ``normal`` (3,) from b towards a, ``robot_speed`` m/s, the commanded velocity of the robot's point along
    -normal (positive: the robot moved towards b), and ``other_speed`` m/s, b's velocity along +normal (positive: b
    moved towards the robot; 0 for a static body, set by the environment for a replayed person).
    """

    link_a: str
    link_b: str
    depth: float
    substep: int = 0
    point: tuple[float, float, float] | None = None
    other_point: tuple[float, float, float] | None = None
    normal: tuple[float, float, float] | None = None
    robot_speed: float = 0.0
    other_speed: float = 0.0


class BulletRobot:
    """One robot in its own pybullet DIRECT client (no display), base fixed, gravity on.

    ``step(q_target)`` drives the joints of ``joint_names`` to q_target by pybullet's position control over
    ``substeps`` physics steps; every other movable joint is held where ``reset`` put it. Self-contacts are
    reported between links that are not adjacent: links one movable joint apart (through links without collision
    geometry) and links rigidly fixed together cannot collide in a way control could change, and pybullet ignores
    them here; so does it pairs that a task finds overlapping at its start (``exempt_touching``). Every other pair
    counts, a held joint (a tucked arm, the head, the fingers) separating links as a moving one does.

    Args:
        body: the articulated body the URDF is written from (``bullet_urdf``).
        joint_names: the controlled joints, in the order of q.
        dt: the control period, seconds (paper IV-B: 60 Hz).
        substeps: physics steps per control period (the authors': 4, at 240 Hz).
        collision: what collides, "visual" or "urdf" (``bullet_urdf``).
    """

    def __init__(self, body: ArticulatedBody, joint_names: tuple[str, ...], dt: float = 1 / 60, substeps: int = 4,
                 collision: str = "visual"):
        import pybullet

        self.p = pybullet
        self.client = pybullet.connect(pybullet.DIRECT)
        # Its simulation goes when the robot does (an environment a cache let go, a failed set-up), not only on
        # close(): each holds the robot's convex pieces and the person's.
        self._disconnect = weakref.finalize(self, _disconnect, pybullet, self.client)
        self.dt, self.substeps = dt, substeps
        pybullet.setTimeStep(dt / substeps, physicsClientId=self.client)
        pybullet.setGravity(0, 0, -9.81, physicsClientId=self.client)
        self.robot = pybullet.loadURDF(str(bullet_urdf(body, collision)), useFixedBase=True,
                                       flags=pybullet.URDF_USE_SELF_COLLISION, physicsClientId=self.client)
        self.link_names: dict[int, str] = {-1: self._call("getBodyInfo", self.robot)[0].decode()}
        self.joint_index: dict[str, int] = {}
        self._parent: dict[int, int] = {}
        self._movable: dict[int, bool] = {}
        for k in range(self._call("getNumJoints", self.robot)):
            info = self._call("getJointInfo", self.robot, k)
            self.joint_index[info[1].decode()] = k
            self.link_names[k] = info[12].decode()
            self._parent[k] = info[16]
            self._movable[k] = info[2] != pybullet.JOINT_FIXED
        missing = [n for n in joint_names if n not in self.joint_index]
        if missing:
            raise InputError(f"joints not in the simulated robot: {', '.join(missing)}")
        self._link_index = {name: k for k, name in self.link_names.items()}
        self.joint_names = tuple(joint_names)
        self._controlled = [self.joint_index[n] for n in joint_names]
        self._exempt_pairs()
        self._overlaps: dict[tuple[int, int, int], dict] = {}  # (body, link, its link) -> the deepest overlap
        self._command = np.zeros(len(self._controlled))  # the joint velocities of the period being simulated

    def _call(self, name: str, *args, **kwargs):
        return getattr(self.p, name)(*args, **kwargs, physicsClientId=self.client)

    def _has_collision(self, link: int) -> bool:
        return bool(self._call("getCollisionShapeData", self.robot, link))

    def _exempt_pairs(self) -> None:
        """Turn off contacts between links one joint apart or rigidly joined (see the class docstring)."""
        with_shape = {k for k in self.link_names if self._call("getCollisionShapeData", self.robot, k)}

        def rigid_root(k: int) -> int:  # the link that k moves with: up through fixed joints
            while k != -1 and not self._movable[k]:
                k = self._parent[k]
            return k

        group = {k: rigid_root(k) for k in self.link_names}
        shaped_groups = {group[k] for k in with_shape}

        def group_above(root: int) -> int:  # across one movable joint, then up to a group with geometry
            above = -2 if root == -1 else group[self._parent[root]]
            while above not in shaped_groups and above >= 0:
                above = group[self._parent[above]]
            return above

        above = {g: group_above(g) for g in shaped_groups}
        self.exempt: set[tuple[str, str]] = set()
        links = sorted(with_shape)
        for i, a in enumerate(links):
            for b in links[i + 1:]:
                ga, gb = group[a], group[b]
                if ga == gb or above[ga] == gb or above[gb] == ga:
                    self._exempt(a, b)

    def _exempt(self, a: int, b: int) -> None:
        self._call("setCollisionFilterPair", self.robot, self.robot, a, b, 0)
        self.exempt.add(tuple(sorted((self.link_names[a], self.link_names[b]))))

    def exempt_touching(self, q: np.ndarray, held: dict[str, float] | None = None) -> list[tuple[str, str]]:
        """Also exempt the pairs of links that overlap at q (dof,) with ``held`` (the task's start): a contact
        present before the robot moves is the model's, not the controller's. Returns those pairs, sorted."""
        self.reset(q, held)
        touching = sorted({(a, b) for (body, a, b) in self._overlaps if body == self.robot})
        for a, b in touching:
            self._exempt(a, b)
        self.detect()  # the pose's overlaps without the pairs just exempted
        return sorted(tuple(sorted((self.link_names[a], self.link_names[b]))) for a, b in touching)

    def reset(self, q: np.ndarray, held: dict[str, float] | None = None) -> None:
        """Put the controlled joints at q (dof,) and the joints in ``held`` at their values, at rest."""
        self._command = np.zeros(len(self._controlled))
        for name, value in {**dict(zip(self.joint_names, np.asarray(q, dtype=float))), **(held or {})}.items():
            self._call("resetJointState", self.robot, self.joint_index[name], float(value), 0.0)
        held_indices = [k for k, m in self._movable.items() if m and k not in self._controlled]
        if held_indices:  # hold every other joint where it is, against gravity
            positions = [self._call("getJointState", self.robot, k)[0] for k in held_indices]
            self._call("setJointMotorControlArray", self.robot, held_indices, self.p.POSITION_CONTROL,
                       targetPositions=positions)
        self.detect()

    def q(self) -> np.ndarray:
        """(dof,) the controlled joints' positions, radians or metres."""
        return np.array([s[0] for s in self._call("getJointStates", self.robot, self._controlled)])

    def step(self, q_target: np.ndarray, qdot: np.ndarray | None = None) -> None:
        """Drive the controlled joints towards q_target (dof,) for one control period; with ``qdot`` (dof,) the
        motors also track that velocity. Position targets alone move the joints at about a third of
        (q_target - q) / dt here (pybullet's position gain, 0.1 per physics step, over 4 steps); with the
        velocity too, at 1.2 times it (the position term adds to the velocity term; pybullet's velocity control
        would follow it exactly). Measured by ``benchmarks/bench_tracking.py``."""
        velocities = {} if qdot is None else {"targetVelocities": [float(v) for v in qdot]}
        self._command = (np.asarray(q_target, dtype=np.float64) - self.q()) / self.dt if qdot is None else \
            np.asarray(qdot, dtype=np.float64)
        self._call("setJointMotorControlArray", self.robot, self._controlled, self.p.POSITION_CONTROL,
                   targetPositions=[float(v) for v in q_target], **velocities)
        self._simulate()

    def step_velocity(self, qdot: np.ndarray) -> None:
        """Drive the controlled joints at qdot (dof,) rad/s or m/s by pybullet's velocity control for one control
        period: the joints follow it (1.00 of the command in ``benchmarks/bench_tracking.py``), where position
        targets lag or overshoot it (``step``)."""
        self._call("setJointMotorControlArray", self.robot, self._controlled, self.p.VELOCITY_CONTROL,
                   targetVelocities=[float(v) for v in qdot])
        self._command = np.asarray(qdot, dtype=np.float64)
        self._simulate()

    def drive(self, qdot: np.ndarray, lower: np.ndarray, upper: np.ndarray, how: str = "velocity") -> None:
        """Move the controlled joints by qdot (dof,) rad/s or m/s for one control period, the period's end kept
        within [lower, upper] (dof,): by velocity control, position targets with the velocity, or position targets
        alone (``DRIVES``)."""
        q = self.q()
        q_target = np.clip(q + np.asarray(qdot, dtype=np.float64) * self.dt, lower, upper)
        if how == "velocity":
            self.step_velocity((q_target - q) / self.dt)
        elif how == "position+velocity":  # the motors track the velocity too: position targets alone lag it
            self.step(q_target, (q_target - q) / self.dt)
        else:
            self.step(q_target)

    def _simulate(self) -> None:
        """One control period of physics, every overlap of the robot kept from each sub-step: a link that passes
        through another within a period counts, not only one still inside it at the period's end."""
        self._overlaps = {}
        for substep in range(self.substeps):
            self._call("stepSimulation")
            self._record_overlaps(substep)

    def _record_overlaps(self, substep: int) -> None:
        """Keep each (body, link, its link) pair's overlap: where and how fast it began, and its deepest so far."""
        for c in self._call("getContactPoints", self.robot):  # the robot as body A: itself and every other body
            key, depth = (c[2], c[3], c[4]), -c[8]
            if depth <= 0:  # within pybullet's contact margin, not overlapping
                continue
            if key in self._overlaps:
                self._overlaps[key]["depth"] = max(self._overlaps[key]["depth"], depth)
                continue
            normal = np.asarray(c[7], dtype=float)
            self._overlaps[key] = {"depth": depth, "substep": substep, "point": tuple(c[5]), "other_point": tuple(c[6]),
                                   "normal": tuple(normal),
                                   "robot_speed": float(-self._point_velocity(c[3], np.asarray(c[5])) @ normal)}

    def _point_velocity(self, link: int, point: np.ndarray) -> np.ndarray:
        """(3,) m/s, world: the velocity the period's command gives the robot's body point of ``link`` now at
        ``point`` (3,) world (its Jacobian times the commanded joint velocities): what the robot did, apart from
        the push back the contact itself gives its links in the physics."""
        if link == -1:  # the fixed base
            return np.zeros(3)
        movable = [k for k in sorted(self._movable) if self._movable[k]]  # pybullet's degrees of freedom, in order
        q = [s[0] for s in self._call("getJointStates", self.robot, movable)]
        command = dict(zip(self._controlled, self._command))
        qdot = [float(command.get(k, 0.0)) for k in movable]
        centre, orientation = self._call("getLinkState", self.robot, link, computeForwardKinematics=1)[:2]
        rotation = np.array(self._call("getMatrixFromQuaternion", orientation)).reshape(3, 3)
        local = rotation.T @ (point - np.asarray(centre))  # pybullet's Jacobians take points about the link's COM
        linear, _ = self._call("calculateJacobian", self.robot, link, [float(v) for v in local], q, [0.0] * len(q),
                               [0.0] * len(q))
        return np.asarray(linear) @ np.asarray(qdot)

    def detect(self) -> None:
        """The overlaps of the pose as it stands (after ``reset`` or ``move``), without stepping the physics."""
        self._call("performCollisionDetection")
        self._overlaps = {}
        self._record_overlaps(0)

    def contacts(self, min_depth: float = 0.0) -> list[Contact]:
        """Self-contacts of the last control period between links that are not exempt, overlapping by more than
        ``min_depth`` metres in any of its sub-steps (0: any overlap), deepest first."""
        found = [Contact(self.link_names[a], self.link_names[b], **overlap)
                 for (body, a, b), overlap in self._overlaps.items()
                 if body == self.robot and overlap["depth"] > min_depth]
        return sorted(found, key=lambda c: -c.depth)

    def contacts_with(self, others: dict[int, str], min_depth: float = 0.0) -> list[Contact]:
        """Contacts of the last control period between the robot and the bodies ``others`` (id -> the name to
        report: ``add_box``'s ids, a ``PosedBody``'s ``names``), overlapping by more than ``min_depth`` metres in
        any of its sub-steps, deepest first."""
        found = [Contact(self.link_names[a], others[body], **overlap)
                 for (body, a, _), overlap in self._overlaps.items()
                 if body in others and overlap["depth"] > min_depth]
        return sorted(found, key=lambda c: -c.depth)

    def add_box(self, half_extents, centre, rgba=(0.72, 0.55, 0.38, 1.0)) -> int:
        """A static box (half extents (3,) metres, centre (3,) world) that collides with the robot; its body id."""
        half = [float(v) for v in half_extents]
        shape = self._call("createCollisionShape", self.p.GEOM_BOX, halfExtents=half)
        visual = self._call("createVisualShape", self.p.GEOM_BOX, halfExtents=half, rgbaColor=list(rgba))
        return self._call("createMultiBody", baseMass=0, baseCollisionShapeIndex=shape,
                          baseVisualShapeIndex=visual, basePosition=[float(v) for v in centre])

    def add_posed_body(self, body: ArticulatedBody) -> "PosedBody":
        """Another articulated body in this simulation (a person), posed from outside every step
        (``PosedBody.pose``); it collides with the robot, not with itself."""
        return PosedBody(self, body)

    def point_on_link(self, link: str, offset: np.ndarray) -> np.ndarray:
        """(3,) metres, world frame: the point ``offset`` (3,) of link ``link``'s URDF frame, as simulated."""
        index = self._link_index[link]
        if index == -1:
            position, orientation = self._call("getBasePositionAndOrientation", self.robot)
        else:
            state = self._call("getLinkState", self.robot, index, computeForwardKinematics=True)
            position, orientation = state[4], state[5]
        rotation = np.array(self._call("getMatrixFromQuaternion", orientation)).reshape(3, 3)
        return rotation @ np.asarray(offset, dtype=float) + np.asarray(position)

    def add_marker(self, position: np.ndarray, radius: float = 0.02, rgba=(0.1, 0.8, 0.1, 1.0)) -> int:
        """A small sphere to look at (no collision): a target in a rendered picture."""
        shape = self._call("createVisualShape", self.p.GEOM_SPHERE, radius=radius, rgbaColor=list(rgba))
        return self._call("createMultiBody", baseMass=0, baseVisualShapeIndex=shape,
                          basePosition=[float(v) for v in position])

    def add_cylinder(self, radius: float, length: float, rgba=(0.9, 0.9, 0.95, 1.0)) -> int:
        """A cylinder along its z axis to look at (no collision): an object carried in a rendered picture."""
        shape = self._call("createVisualShape", self.p.GEOM_CYLINDER, radius=radius, length=length,
                           rgbaColor=list(rgba))
        return self._call("createMultiBody", baseMass=0, baseVisualShapeIndex=shape)

    def move(self, body: int, pose: np.ndarray) -> None:
        """Put body ``body`` (a marker, an object) at the world pose (4, 4)."""
        position, orientation = _position_quaternion(np.asarray(pose, dtype=np.float64))
        self._call("resetBasePositionAndOrientation", body, position, orientation)

    def render(self, width: int = 480, height: int = 360, eye=(1.45, -0.95, 1.45), look_at=(0.2, 0.0, 0.85),
               fov: float = 45.0) -> tuple[np.ndarray, np.ndarray]:
        """An RGB picture (height, width, 3) uint8 by pybullet's TinyRenderer (no display needed), and the
        (4, 4) matrix that takes world points to pixel coordinates (``project``)."""
        view = self._call("computeViewMatrix", list(eye), list(look_at), [0, 0, 1])
        projection = self._call("computeProjectionMatrixFOV", fov, width / height, 0.05, 10.0)
        image = self._call("getCameraImage", width, height, view, projection, renderer=self.p.ER_TINY_RENDERER)
        rgb = np.reshape(image[2], (height, width, 4))[:, :, :3].astype(np.uint8)
        # pybullet's matrices are column-major OpenGL ones; pixels flip y.
        clip = np.array(projection).reshape(4, 4).T @ np.array(view).reshape(4, 4).T
        to_pixels = np.array([[width / 2, 0, 0, width / 2], [0, -height / 2, 0, height / 2], [0, 0, 1, 0],
                              [0, 0, 0, 1]])
        return rgb, to_pixels @ clip

    def close(self) -> None:
        self._disconnect()
        self.client = None

    def __enter__(self) -> "BulletRobot":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _disconnect(pybullet, client: int) -> None:
    if pybullet.isConnected(client):
        pybullet.disconnect(client)


class PosedBody:
    """An articulated body in a BulletRobot's simulation that does not react (a person who pays the robot no
    attention, paper IV-C): each link is a static body of its own, its collision shape the convex pieces of its
    mesh (``convex_pieces``, as for the robot), put where ``pose(q, root)`` says every control step. Static
    bodies cost the physics nothing but their contacts; a jointed multibody held by motors made each step 3.7
    times slower here. It collides with the robot, not with itself.
    """

    def __init__(self, sim: BulletRobot, body: ArticulatedBody, cache: Path = CACHE):
        self.sim, self.body = sim, body
        folder = cache / f"{body.name}-{body.fingerprint}"
        folder.mkdir(parents=True, exist_ok=True)
        self.ids: dict[str, int] = {}
        for name, link in zip(body.link_names, body.links):
            mesh = link.as_mesh()
            pieces = _convex_pieces(link.parts, pieces_file(body, name, cache), cache)
            self.ids[name] = self._link_body(pieces, _export(mesh, folder / f"{name}_visual.obj")
                                             if not (folder / f"{name}_visual.obj").is_file()
                                             else folder / f"{name}_visual.obj")
        self.id_set = frozenset(self.ids.values())
        self.names = {v: k for k, v in self.ids.items()}

    def _link_body(self, pieces: Path, visual: Path) -> int:
        files = []  # one file per convex piece: pybullet's shape arrays take mesh files, each made convex
        for k, hull in enumerate(read_pieces(pieces)):
            file = pieces.parent / f"{pieces.stem}.{k:03d}.obj"
            files.append(file if file.is_file() else _export(hull, file))
        shape = self.sim._call("createCollisionShapeArray", shapeTypes=[self.sim.p.GEOM_MESH] * len(files),
                               fileNames=[str(f) for f in files])
        look = self.sim._call("createVisualShape", self.sim.p.GEOM_MESH, fileName=str(visual),
                              rgbaColor=[0.25, 0.45, 0.85, 1.0])
        return self.sim._call("createMultiBody", baseMass=0, baseCollisionShapeIndex=shape,
                              baseVisualShapeIndex=look)

    def pose(self, q: np.ndarray, root: np.ndarray) -> None:
        """Put the body in configuration q (dof,) in ``body.joint_names`` order with its base frame at ``root``
        (4, 4) in the world (world = root @ body frame; the body frame already turned z-up)."""
        self.place(np.asarray(root, dtype=np.float64) @ self.body.link_poses(q)[0])

    def place(self, poses: np.ndarray) -> None:
        """Put every link at its world pose, (L, 4, 4) in ``body.link_names`` order (a clip's frames posed in one
        batch beforehand)."""
        for name, pose in zip(self.body.link_names, poses):
            position, orientation = _position_quaternion(pose)
            self.sim._call("resetBasePositionAndOrientation", self.ids[name], position, orientation)

    def link_frame(self, link: str) -> np.ndarray:
        """(4, 4) world pose of link ``link``'s frame, as simulated."""
        position, orientation = self.sim._call("getBasePositionAndOrientation", self.ids[link])
        return _matrix(position, orientation)

    def ignore(self, other: int) -> None:
        """No contacts between this body and body ``other`` (the person and the table they lean on)."""
        for link in self.ids.values():
            self.sim._call("setCollisionFilterPair", link, other, -1, -1, 0)


def _matrix(position, quaternion) -> np.ndarray:
    import pybullet

    pose = np.eye(4)
    pose[:3, :3] = np.array(pybullet.getMatrixFromQuaternion(quaternion)).reshape(3, 3)
    pose[:3, 3] = position
    return pose


def _position_quaternion(pose: np.ndarray) -> tuple[list[float], list[float]]:
    """A (4, 4) pose as pybullet's position and (x, y, z, w) quaternion."""
    import trimesh

    w, x, y, z = trimesh.transformations.quaternion_from_matrix(pose)
    return [float(v) for v in pose[:3, 3]], [float(x), float(y), float(z), float(w)]


def project(camera: np.ndarray, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pixel coordinates (N, 2) of world points (N, 3) metres through ``render``'s camera matrix, and their depth
    order key (N,): larger is farther."""
    homogeneous = np.concatenate([points, np.ones((len(points), 1))], axis=1) @ camera.T
    return homogeneous[:, :2] / homogeneous[:, 3:4], homogeneous[:, 2] / homogeneous[:, 3]
