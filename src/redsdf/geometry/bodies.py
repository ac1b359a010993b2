"""Bodies as unions of triangle-mesh parts: mesh files, URDF visuals, and the demo objects."""

from __future__ import annotations

import hashlib
import importlib.metadata
import logging
import os
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np
import trimesh

from redsdf.errors import MeshError

# Demo objects shipped by dependencies the project installs anyway (paper Fig. 4 and 5).
DEMO_BODIES = ("table", "human")


@dataclass(frozen=True)
class Body:
    """A rigid body as a union of triangle meshes, in its base frame (metres).

    Parts may overlap (a table is a top and four legs); the signed distance of the body is the
    minimum over parts. ``joint_names`` is empty for a static body: its configuration q has length 0.
    """

    name: str
    parts: tuple[trimesh.Trimesh, ...]
    joint_names: tuple[str, ...] = field(default=())

    @property
    def dof(self) -> int:
        """Length of the configuration vector q."""
        return len(self.joint_names)

    @property
    def vertices(self) -> np.ndarray:
        """(V, 3) float64 metres: vertices of all parts."""
        return np.concatenate([p.vertices for p in self.parts])

    @property
    def centre(self) -> np.ndarray:
        """(3,) float64 metres: centre of the axis-aligned bounding box, the paper's x_c (III-A)."""
        lo, hi = self.bounds
        return (lo + hi) / 2

    @property
    def bounds(self) -> np.ndarray:
        """(2, 3) float64 metres: lower and upper corner of the bounding box."""
        v = self.vertices
        return np.stack([v.min(axis=0), v.max(axis=0)])

    @property
    def radius(self) -> float:
        """Bounding radius around ``centre`` in metres: the paper's characteristic size r (III-A)."""
        return float(np.linalg.norm(self.vertices - self.centre, axis=1).max())

    @property
    def face_count(self) -> int:
        return int(sum(len(p.faces) for p in self.parts))

    @property
    def fingerprint(self) -> str:
        """Short sha256 of the geometry (vertices to 0.1 mm, ``fingerprint_grid``; faces): tells bodies apart in
        checkpoints."""
        digest = hashlib.sha256()
        for part in self.parts:
            digest.update(fingerprint_grid(part.vertices, 4).astype(np.float32).tobytes())
            digest.update(np.asarray(part.faces, dtype=np.int64).tobytes())
        return digest.hexdigest()[:16]

    def describe(self) -> dict:
        """JSON-able summary stored with datasets and checkpoints."""
        return {"name": self.name, "fingerprint": self.fingerprint, "centre": self.centre.tolist(),
                "radius": self.radius, "parts": len(self.parts), "faces": self.face_count,
                "joint_names": list(self.joint_names)}

    def as_mesh(self) -> trimesh.Trimesh:
        """All parts concatenated into one mesh (overlaps kept), e.g. for export or rendering."""
        return trimesh.util.concatenate(list(self.parts))


GRID_OFFSET = 0.1234567  # of a grid step: a decimal with two digits more than the grid is 0.003 steps from a boundary


def fingerprint_grid(values, decimals: int) -> np.ndarray:
    """``values`` rounded to ``decimals`` on a grid shifted by ``GRID_OFFSET`` of its step, for hashing.

    Plain rounding puts a CAD mesh's coordinates (millimetres with two decimals, 0.05 mm = half of 0.1 mm) on the
    rounding boundaries, where the last bits of a loader's or the kinematics' products, which differ between
    kinds of CPU, decide the side (two TIAGo++ links flipped on an AMD EPYC against the machine the shipped
    models were made on); on the shifted grid such values stay far from a boundary."""
    step = 10.0 ** -decimals
    return np.round(np.asarray(values, dtype=np.float64) + GRID_OFFSET * step, decimals)


def bounding_ball(vertices: np.ndarray) -> tuple[np.ndarray, float]:
    """Centre (3,) of the bounding box of vertices (V, 3) metres, and the radius around it that holds them all:
    the paper's x_c and characteristic size r (III-A)."""
    centre = (vertices.min(axis=0) + vertices.max(axis=0)) / 2
    return centre, float(np.linalg.norm(vertices - centre, axis=1).max())


def piece_boxes(body: Body) -> np.ndarray:
    """(K, 2, 3) float32 lower and upper corners of each part's axis-aligned box, metres, body frame."""
    return np.array([p.bounds for p in body.parts], dtype=np.float32)


def split_by_place(body: Body, max_area: float) -> list[Body]:
    """``body``'s parts in clusters of whole parts, each at most ``max_area`` square metres of surface where a
    single part allows, by recursive bisection of the parts' centroids along their widest axis at half the area.

    The minimum over the clusters' signed distances is the body's (parts are never cut), so a field per cluster
    composes to the union; clusters by place keep each one's bounding sphere small. Names are ``NAME.K``; a body
    within ``max_area`` comes back alone, unchanged.
    """
    if max_area <= 0:
        raise ValueError(f"max_area must be positive, got {max_area}")
    areas = np.array([p.area for p in body.parts])
    centroids = np.array([p.centroid for p in body.parts]).reshape(-1, 3)

    def split(members: np.ndarray) -> list[np.ndarray]:
        if len(members) == 1 or areas[members].sum() <= max_area:
            return [members]
        spread = np.ptp(centroids[members], axis=0)
        order = members[np.argsort(centroids[members, int(np.argmax(spread))], kind="stable")]
        cut = int(np.clip(np.searchsorted(np.cumsum(areas[order]), areas[order].sum() / 2) + 1, 1, len(order) - 1))
        return split(order[:cut]) + split(order[cut:])

    clusters = split(np.arange(len(body.parts)))
    if len(clusters) == 1:
        return [body]
    return [Body(f"{body.name}.{k}", tuple(body.parts[i] for i in sorted(members)), body.joint_names)
            for k, members in enumerate(clusters)]


class Reach:
    """``centre`` and ``radius`` of a body that moves: the bounding ball of its ``_reference_vertices`` (V, 3),
    its vertices over sampled configurations, which the subclass provides."""

    @cached_property
    def _ball(self) -> tuple[np.ndarray, float]:
        return bounding_ball(self._reference_vertices)

    @property
    def centre(self) -> np.ndarray:
        """(3,) metres: centre of the box around the body over sampled configurations, the paper's x_c (III-A)."""
        return self._ball[0]

    @property
    def radius(self) -> float:
        """Metres: radius around ``centre`` that holds the body in every configuration sampled."""
        return self._ball[1]


def clean_part(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    """Merge duplicated vertices (texture seams) and orient faces, so that a closed part is watertight."""
    mesh = trimesh.Trimesh(vertices=np.asarray(mesh.vertices, dtype=np.float64), faces=mesh.faces, process=True)
    mesh.merge_vertices(merge_tex=True, merge_norm=True)
    mesh.update_faces(mesh.nondegenerate_faces())
    mesh.remove_unreferenced_vertices()
    if not mesh.is_watertight:
        trimesh.repair.fill_holes(mesh)
    trimesh.repair.fix_normals(mesh)
    return mesh


def closed_pieces(mesh: trimesh.Trimesh, hull_open: bool = False) -> list[trimesh.Trimesh]:
    """The mesh's connected pieces, each cleaned (``clean_part``), largest first.

    One file or URDF visual often holds several closed pieces (a shell with a ball inside it): taken as one
    part, the ray-parity sign of the exact distance is wrong between them and the inner surfaces are sampled as
    if they bounded the body. As separate parts, the body is their union and an inner surface lies inside
    another part, where sampling drops it.

    With ``hull_open``, a piece that stays open after repair becomes its convex hull, and a flat one is dropped:
    for robot links, which are solids. TIAGo++'s base covers and two arm links are open skins; read as they are,
    the exact distance is that of a sheet of no thickness, positive on both sides (98 % of the points 3 mm
    inside a cover plate came out outside), a crease that no smooth field learns (a 128-wide network of the
    base stayed 3.5 mm off at the median in 12 minutes, its surface 1 cm out).
    """
    pieces = mesh.split(only_watertight=False) if len(mesh.faces) else []
    with np.errstate(invalid="ignore", divide="ignore"):  # trimesh divides by the zero volume of a flat piece
        pieces = [clean_part(p) for p in pieces if len(p.faces) > 0]
        if hull_open:
            pieces = [p if p.is_watertight else _solid_hull(p) for p in pieces]
    return sorted((p for p in pieces if len(p.faces) > 0), key=lambda p: -len(p.faces))


def _solid_hull(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    """The convex hull of an open piece, or an empty mesh where the piece is flat (no volume to bound)."""
    try:
        hull = trimesh.convex.convex_hull(mesh.vertices)
    except Exception:  # qhull raises for coplanar or too few points
        return trimesh.Trimesh()
    return hull if hull.is_watertight and hull.volume > 1e-12 else trimesh.Trimesh()


def load_mesh(path: str | os.PathLike, name: str | None = None) -> Body:
    """A static body from a mesh file (STL, OBJ, PLY, OFF, GLB...), one part per connected object in the file.

    Raises MeshError for a missing, unreadable or empty file, or a mesh without faces.
    """
    path = Path(path)
    if not path.is_file():
        raise MeshError(f"mesh file not found: {path}")
    if path.stat().st_size == 0:
        raise MeshError(f"mesh file is empty: {path}")
    try:
        loaded = trimesh.load(path, force="scene", process=False)
    except Exception as exc:  # trimesh raises many types for unreadable files
        raise MeshError(f"cannot read mesh file {path}: {exc}") from None
    parts = [piece for g in loaded.dump() if isinstance(g, trimesh.Trimesh) and len(g.faces) > 0
             for piece in closed_pieces(clean_part(g))]
    if not parts:
        raise MeshError(f"mesh file has no faces: {path}")
    return Body(name=name or path.stem, parts=tuple(parts))


def example_robot_data_root() -> Path:
    """The folder where the example-robot-data package installed its robots."""
    dist = importlib.metadata.distribution("example-robot-data")
    return Path(dist.locate_file("cmeel.prefix/share/example-robot-data"))


def resolve_package_uri(fname: str, urdf_dir: Path) -> str:
    """Map ``package://example-robot-data/...`` and relative file names of a URDF to paths on disk."""
    prefix = "package://example-robot-data/"
    if fname.startswith(prefix):
        return str(example_robot_data_root() / fname[len(prefix):])
    if fname.startswith("package://"):
        return str(urdf_dir / fname[len("package://"):].split("/", 1)[-1])
    return fname if os.path.isabs(fname) else str(urdf_dir / fname)


def urdf_visual_parts(urdf_path: str | os.PathLike, joint_values: dict[str, float] | None = None
                      ) -> tuple[trimesh.Trimesh, ...]:
    """Visual meshes of a URDF at one configuration, each posed in the base frame (metres)."""
    import yourdfpy  # imported here: only URDF bodies need it

    logging.getLogger("yourdfpy").setLevel(logging.CRITICAL)  # it logs an error for every URDF version attribute

    urdf_path = Path(urdf_path)
    if not urdf_path.is_file():
        raise MeshError(f"URDF file not found: {urdf_path}")
    try:
        robot = yourdfpy.URDF.load(str(urdf_path), load_collision_meshes=False,
                                   filename_handler=lambda fname: resolve_package_uri(fname, urdf_path.parent))
    except Exception as exc:
        raise MeshError(f"cannot parse URDF {urdf_path}: {exc}") from None
    if joint_values:
        robot.update_cfg(joint_values)
    scene = robot.scene
    parts = []
    for node in scene.graph.nodes_geometry:
        transform, geometry_name = scene.graph[node]
        mesh = scene.geometry[geometry_name].copy()
        mesh.apply_transform(transform)
        parts.extend(closed_pieces(clean_part(mesh)))
    if not parts:
        raise MeshError(f"URDF has no visual meshes with faces: {urdf_path}")
    return tuple(parts)


def _table() -> Body:
    """pybullet_data's table (paper Fig. 4): a 1.5 x 1 m top at 0.6 m on four legs, five overlapping boxes."""
    import pybullet_data  # ships with pybullet, a dependency of the project

    urdf = Path(pybullet_data.getDataPath()) / "table" / "table.urdf"
    return Body(name="table", parts=urdf_visual_parts(urdf))


def _human() -> Body:
    """example-robot-data's human.urdf at its zero pose (paper Fig. 5), turned from y-up to z-up."""
    urdf = example_robot_data_root() / "robots" / "human_description" / "robots" / "human.urdf"
    y_up_to_z_up = trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0])
    parts = tuple(p.copy().apply_transform(y_up_to_z_up) for p in urdf_visual_parts(urdf))
    return Body(name="human", parts=parts)


def demo_body(name: str) -> Body:
    """One of the demo objects by name: ``table`` or ``human``."""
    builders = {"table": _table, "human": _human}
    if name not in builders:
        raise MeshError(f"unknown demo object '{name}'; known: {', '.join(DEMO_BODIES)}")
    return builders[name]()


def load_body(source: str | os.PathLike) -> Body:
    """A static body from a demo name (``table``, ``human``) or a mesh file path."""
    if str(source) in DEMO_BODIES and not Path(source).exists():
        return demo_body(str(source))
    return load_mesh(source)
