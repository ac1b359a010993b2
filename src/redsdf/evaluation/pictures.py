"""Pictures of a distance field: slices with contour lines, renders of level-set meshes and point clouds.

Everything here is headless: figures are drawn on matplotlib's Agg canvas and never touch a GUI backend,
and matplotlib, scikit-image and Open3D are imported inside the functions that need them, so that
``import redsdf`` stays light. Every file is written through ``atomic_path``.
"""

from __future__ import annotations

import logging
import os
from pathlib import Path

import numpy as np
import trimesh

from redsdf.atomic import atomic_path
from redsdf.errors import InputError, RedsdfError
from redsdf.evaluation.level_sets import (CHUNK, _check_region, evaluate_distance, level_set_mesh, level_set_points,
                                          save_mesh_ply, save_points_ply)
from redsdf.geometry.bodies import Body
from redsdf.model.field import Field

_AXES = {"x": (0, (1, 2)), "y": (1, (0, 2)), "z": (2, (0, 1))}  # plane normal index, (horizontal, vertical)
_DPI = 120
_log = logging.getLogger("redsdf")


def _new_figure(size: tuple[float, float]):
    """A matplotlib Figure on an Agg canvas: no pyplot, so no GUI backend and no global figure state."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=size)
    FigureCanvasAgg(fig)
    return fig


def _save_figure(fig, out_png: str | os.PathLike) -> Path:
    """Write the figure as PNG through a temporary name; the format is explicit as the temporary ends in .tmp."""
    out_png = Path(out_png)
    with atomic_path(out_png) as tmp:
        fig.savefig(tmp, format="png", dpi=_DPI)
    return out_png


# ---------------------------------------------------------------------------------------------------------------
# Slices


def nice_levels(low: float, high: float, count: int = 10) -> np.ndarray:
    """About ``count`` round contour levels (1, 2 or 5 times a power of ten, metres) in (low, high), without 0.

    0 is left out because the slice draws it on its own, in bold.
    """
    span = high - low
    if not np.isfinite(span) or span <= 0:
        return np.zeros(0)
    raw = span / count
    power = 10.0 ** np.floor(np.log10(raw))
    step = next(m * power for m in (1, 2, 5, 10) if m * power >= raw * (1 - 1e-9))  # 2 * 0.1 < 0.2 in floats
    levels = np.arange(np.ceil(low / step), np.floor(high / step) + 1) * step
    return levels[np.abs(levels) > step * 1e-6]


def _slice_grid(centre: np.ndarray, axis: str, offset: float, half_extent: float, resolution: int):
    """Grid of the plane ``axis = offset``: horizontal (R,) and vertical (R,) coordinates and (R*R, 3) points.

    Point k = i * R + j sits at (horizontal[j], vertical[i]), so distances reshape to (R, R) image rows.
    """
    normal, (h_axis, v_axis) = _AXES[axis]
    horizontal = np.linspace(centre[h_axis] - half_extent, centre[h_axis] + half_extent, resolution)
    vertical = np.linspace(centre[v_axis] - half_extent, centre[v_axis] + half_extent, resolution)
    hh, vv = np.meshgrid(horizontal, vertical)  # (R, R) each, rows along vertical
    points = np.zeros((resolution * resolution, 3))
    points[:, h_axis] = hh.ravel()
    points[:, v_axis] = vv.ravel()
    points[:, normal] = offset
    return horizontal, vertical, points


def _colour_norm(distance: np.ndarray):
    """Diverging norm centred at 0: each side stretched to its own range, so a thin inside still shows."""
    from matplotlib.colors import CenteredNorm, TwoSlopeNorm

    low, high = float(distance.min()), float(distance.max())
    if low < 0 < high:
        return TwoSlopeNorm(vmin=low, vcenter=0.0, vmax=high)
    return CenteredNorm(vcenter=0.0, halfrange=max(abs(low), abs(high), 1e-9))


def _body_section(body: Body, axis: str, offset: float) -> list[np.ndarray]:
    """Cross-sections of each part of the body by the plane ``axis = offset``, as (K, 2) polylines in metres.

    Parts are cut one by one: overlapping parts (a table's legs inside its top) show their own outlines.
    """
    normal, (h_axis, v_axis) = _AXES[axis]
    plane_normal = np.eye(3)[normal]
    lines = []
    for part in body.parts:
        section = part.section(plane_origin=plane_normal * offset, plane_normal=plane_normal)
        if section is None:
            continue
        lines.extend(np.asarray(path)[:, [h_axis, v_axis]] for path in section.discrete)
    return lines


def slice_image(field: Field, out_png: str | os.PathLike, centre, radius: float, q=None, axis: str = "z",
                offset: float = 0.0, half_extent: float | None = None, resolution: int = 300, levels=None,
                title: str | None = None, body: Body | None = None, chunk: int = CHUNK) -> Path:
    """Picture of the field on the plane ``axis = offset``: colour map, contour lines, the 0-level in bold.

    This is the paper's slice view (Fig. 4 and 5); a zoom is a small ``half_extent`` around a surface point.

    Args:
        field: the distance field to draw.
        out_png: PNG file to write.
        centre: (3,) metres, base frame; the square is centred on its projection onto the plane.
        radius: characteristic size in metres; sets the default extent.
        q: (dof,) configuration, or None for a static body.
        axis: "x", "y" or "z", the normal of the plane.
        offset: coordinate of the plane along ``axis`` in metres, base frame (e.g. ``centre[1]`` for axis "y").
        half_extent: half the side of the square in metres; default 1.5 * radius.
        resolution: grid points per side.
        levels: contour levels in metres; default about 10 round values over the range of the slice.
        title: figure title; default names the body and the plane.
        body: if given, its true cross-section is drawn dashed, to compare with the learned 0-level.
        chunk: points per field call.
    Returns:
        the path written.
    """
    centre = _check_region(centre, radius)
    if axis not in _AXES:
        raise InputError(f"axis must be one of x, y, z, got '{axis}'")
    if resolution < 2:
        raise InputError(f"resolution must be at least 2 grid points per side, got {resolution}")
    half_extent = 1.5 * radius if half_extent is None else float(half_extent)
    if not np.isfinite(half_extent) or half_extent <= 0:
        raise InputError(f"half_extent must be a positive number of metres, got {half_extent}")
    horizontal, vertical, points = _slice_grid(centre, axis, float(offset), half_extent, resolution)
    distance = evaluate_distance(field, points, q, chunk).reshape(resolution, resolution)
    levels = nice_levels(distance.min(), distance.max()) if levels is None else np.sort(np.asarray(levels, float))

    fig = _new_figure((6.4, 5.4))
    ax = fig.add_subplot()
    image = ax.pcolormesh(horizontal, vertical, distance, cmap="RdBu_r", norm=_colour_norm(distance),
                          shading="auto", rasterized=True)
    fig.colorbar(image, ax=ax, label="distance (m)")
    _draw_contours(ax, horizontal, vertical, distance, levels)
    handles = _draw_zero_level(ax, horizontal, vertical, distance)
    if body is not None:
        handles += _draw_section(ax, body, axis, float(offset))
    if handles:
        ax.legend(handles=handles, loc="upper right", fontsize=8, framealpha=0.8)
    _, (h_axis, v_axis) = _AXES[axis]
    ax.set_xlim(horizontal[0], horizontal[-1])  # the body's section may reach beyond the grid: keep the grid's view
    ax.set_ylim(vertical[0], vertical[-1])
    ax.set_xlabel(f"{'xyz'[h_axis]} (m)")
    ax.set_ylabel(f"{'xyz'[v_axis]} (m)")
    ax.set_aspect("equal")
    ax.set_title(title or f"{field.body_name or 'field'}: distance on {axis} = {offset:.3f} m")
    fig.tight_layout()
    return _save_figure(fig, out_png)


def _draw_contours(ax, horizontal, vertical, distance, levels: np.ndarray) -> None:
    """Thin labelled contour lines at the levels the slice crosses (0 excluded: it is drawn in bold)."""
    levels = levels[(levels > distance.min()) & (levels < distance.max()) & (levels != 0)]
    if len(levels) == 0:
        return
    # Solid also below 0 (matplotlib dashes negative levels): dashes are kept for the mesh's true section.
    lines = ax.contour(horizontal, vertical, distance, levels=levels, colors="0.25", linewidths=0.6,
                       linestyles="solid")
    ax.clabel(lines, lines.levels[::2], inline=True, fontsize=7, fmt=lambda v: f"{v:g}")


def _draw_zero_level(ax, horizontal, vertical, distance) -> list:
    """The learned surface, bold black; returns its legend handle, or none if the slice misses the surface."""
    from matplotlib.lines import Line2D

    if not distance.min() < 0 < distance.max():
        return []
    ax.contour(horizontal, vertical, distance, levels=[0.0], colors="black", linewidths=2.0)
    return [Line2D([], [], color="black", linewidth=2.0, label="learned 0-level")]


def _draw_section(ax, body: Body, axis: str, offset: float) -> list:
    """The body's true cross-section, thin and dashed; returns its legend handle if the plane cuts the body."""
    from matplotlib.lines import Line2D

    lines = _body_section(body, axis, offset)
    for line in lines:
        ax.plot(line[:, 0], line[:, 1], color="limegreen", linestyle="--", linewidth=1.0)
    if not lines:
        return []
    return [Line2D([], [], color="limegreen", linestyle="--", linewidth=1.0, label="mesh section")]


# ---------------------------------------------------------------------------------------------------------------
# Renders of level sets


def _decimate(mesh: trimesh.Trimesh, max_faces: int) -> trimesh.Trimesh:
    """At most ``max_faces`` faces, by Open3D's quadric decimation, which keeps the shape better than dropping faces."""
    if len(mesh.faces) <= max_faces:
        return mesh
    import open3d as o3d  # heavy: only for large meshes

    o3d_mesh = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(np.asarray(mesh.vertices, np.float64)),
                                         o3d.utility.Vector3iVector(np.asarray(mesh.faces, np.int32)))
    simple = o3d_mesh.simplify_quadric_decimation(target_number_of_triangles=int(max_faces))
    return trimesh.Trimesh(vertices=np.asarray(simple.vertices), faces=np.asarray(simple.triangles), process=True)


def _view_direction(elev: float, azim: float) -> np.ndarray:
    """(3,) unit vector from the scene towards matplotlib's 3D camera at (elev, azim) degrees."""
    e, a = np.radians(elev), np.radians(azim)
    return np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)])


def _shaded_colours(mesh: trimesh.Trimesh, view: tuple[float, float], base=(0.55, 0.7, 0.9)) -> np.ndarray:
    """(F, 4) RGBA face colours, Lambert-shaded by a light above and to the left of the camera."""
    camera = _view_direction(*view)
    light = camera + np.array([0.0, 0.0, 0.6]) + 0.4 * np.cross([0.0, 0.0, 1.0], camera)
    light /= np.linalg.norm(light)
    # Two-sided, so faces a learned field winds inconsistently are not black.
    lambert = np.abs(mesh.face_normals @ light)
    shade = 0.25 + 0.75 * lambert  # ambient floor keeps faces turned away readable
    rgb = np.clip(np.asarray(base)[None, :] * shade[:, None], 0, 1)
    return np.hstack([rgb, np.ones((len(rgb), 1))])


def _set_equal_3d(ax, points: np.ndarray) -> None:
    """Equal scale on the three axes: a cube around the points' bounding box, axes labelled in metres."""
    lo, hi = points.min(axis=0), points.max(axis=0)
    middle, half = (lo + hi) / 2, max(float((hi - lo).max()) / 2, 1e-6)
    ax.set_xlim(middle[0] - half, middle[0] + half)
    ax.set_ylim(middle[1] - half, middle[1] + half)
    ax.set_zlim(middle[2] - half, middle[2] + half)
    ax.set_box_aspect((1, 1, 1))
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")


def render_mesh(mesh: trimesh.Trimesh, out_png: str | os.PathLike, title: str | None = None,
                view: tuple[float, float] = (25.0, -55.0), max_faces: int = 30000) -> Path:
    """Headless 3D picture of a mesh with Lambert-like shading from its face normals.

    Args:
        mesh: vertices in metres, base frame.
        out_png: PNG file to write.
        title: figure title.
        view: camera (elevation, azimuth) in degrees, matplotlib's convention; the default looks down
              at the front-left corner, so that three sides of a box show.
        max_faces: meshes with more faces are decimated first, to keep drawing time bounded.
    Returns:
        the path written.
    """
    import mpl_toolkits.mplot3d  # noqa: F401  registers the 3d projection
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    if len(mesh.faces) == 0:
        raise InputError("cannot render a mesh with no faces")
    mesh = _decimate(mesh, max_faces)
    fig = _new_figure((6.0, 6.0))
    ax = fig.add_subplot(projection="3d")
    colours = _shaded_colours(mesh, view)
    # Edges in the face's own colour hide the antialiasing seams between neighbouring triangles.
    ax.add_collection3d(Poly3DCollection(mesh.triangles, facecolors=colours, edgecolors=colours, linewidths=0.3))
    _set_equal_3d(ax, np.asarray(mesh.vertices))
    ax.view_init(elev=view[0], azim=view[1])
    if title:
        ax.set_title(title)
    fig.tight_layout()
    return _save_figure(fig, out_png)


def render_points(points: np.ndarray, out_png: str | os.PathLike, title: str | None = None,
                  body: Body | None = None, view: tuple[float, float] = (25.0, -55.0),
                  max_points: int = 20000, seed: int = 0) -> Path:
    """Headless 3D scatter of points coloured by height, optionally over a faint picture of the body.

    Args:
        points: (N, 3) metres, base frame.
        out_png: PNG file to write.
        title: figure title.
        body: if given, its mesh is drawn faintly inside the points.
        view: camera (elevation, azimuth) in degrees.
        max_points: a random subset of this many is drawn when there are more.
        seed: seed of that subset.
    Returns:
        the path written.
    """
    import mpl_toolkits.mplot3d  # noqa: F401  registers the 3d projection
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3 or len(points) == 0:
        raise InputError(f"points must have shape (N, 3) with N > 0, got {points.shape}")
    if len(points) > max_points:
        points = points[np.random.default_rng(seed).choice(len(points), max_points, replace=False)]
    fig = _new_figure((6.0, 6.0))
    ax = fig.add_subplot(projection="3d")
    extent = points
    if body is not None:
        mesh = _decimate(body.as_mesh(), 5000)
        colours = _shaded_colours(mesh, view, base=(0.5, 0.5, 0.5))
        colours[:, 3] = 0.25
        ax.add_collection3d(Poly3DCollection(mesh.triangles, facecolors=colours, edgecolors="none"))
        extent = np.vstack([points, mesh.vertices])
    ax.scatter(points[:, 0], points[:, 1], points[:, 2], c=points[:, 2], cmap="viridis", s=1.0,
               linewidths=0, alpha=0.6)
    _set_equal_3d(ax, extent)
    ax.view_init(elev=view[0], azim=view[1])
    if title:
        ax.set_title(title)
    fig.tight_layout()
    return _save_figure(fig, out_png)


# ---------------------------------------------------------------------------------------------------------------
# The standard set


def zoom_point(body: Body) -> np.ndarray:
    """(3,) metres, base frame: a point of the body's outer surface where a z slice cuts it across.

    The centroid of the face furthest along +x among faces that are steeper than 60 degrees from horizontal.
    The closest point to some target would often land on an edge or on a horizontal face (a table top), where
    the z plane only grazes the surface; a steep face's centroid is cut cleanly.
    """
    mesh = body.as_mesh()
    centres = mesh.triangles_center
    steep = np.abs(mesh.face_normals[:, 2]) < 0.5
    candidates = centres[steep] if steep.any() else centres  # a flat body has no steep face: take any
    return candidates[np.argmax(candidates[:, 0])].astype(np.float64)


def write_pictures(field: Field, body: Body, out_dir: str | os.PathLike, q=None, resolution: int = 300,
                   mesh_resolution: int = 96, point_count: int = 20000, level: float = 0.2,
                   zoom: float = 0.1, seed: int = 0) -> list[Path]:
    """The pictures to look at after training, written into ``out_dir``.

    Files: ``slice_x.png``, ``slice_y.png``, ``slice_z.png`` through the body's centre (true section dashed);
    ``slice_z_zoom.png``, a z slice of half-side ``zoom * radius`` around ``zoom_point(body)``, facing +x;
    ``zero_level.ply`` and ``zero_level.png``, the learned surface by marching cubes; ``level_0.20.ply`` and
    ``level_0.20.png``, the point cloud of the ``level`` m isosurface (named after ``level``).

    Args:
        field: the learned field of ``body``.
        body: the body, for its centre, radius and true cross-sections.
        out_dir: folder to write into; created if missing.
        q: (dof,) configuration, or None for a static body.
        resolution: grid points per side of each slice.
        mesh_resolution: grid points per axis for marching cubes.
        point_count: samples for the level-set point cloud.
        level: distance of the point-cloud isosurface in metres (paper Fig. 1: 0.2).
        zoom: half-side of the zoomed slice over the body's radius.
        seed: seed of the point-cloud sampler.
    Returns:
        the paths written, in the order listed above.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    centre, radius = body.centre, body.radius
    name = field.body_name or body.name
    written = []
    for axis, index in (("x", 0), ("y", 1), ("z", 2)):
        written.append(slice_image(field, out_dir / f"slice_{axis}.png", centre, radius, q, axis=axis,
                                   offset=float(centre[index]), resolution=resolution, body=body,
                                   title=f"{name}: {axis} = {centre[index]:.3f} m through the centre"))
    point = zoom_point(body)
    written.append(slice_image(field, out_dir / "slice_z_zoom.png", point, radius, q, axis="z",
                               offset=float(point[2]), half_extent=zoom * radius, resolution=resolution,
                               body=body, title=f"{name}: zoom at {np.round(point, 3).tolist()} m"))
    # A field that is still far from its body (a few steps of training) may have no 0-level set on the grid,
    # or no converging level-set points: say so and keep the slices rather than fail after writing them.
    try:
        mesh = level_set_mesh(field, centre, radius, q, level=0.0, resolution=mesh_resolution)
        written.append(save_mesh_ply(mesh, out_dir / "zero_level.ply"))
        written.append(render_mesh(mesh, out_dir / "zero_level.png", title=f"{name}: learned 0-level set"))
    except RedsdfError as exc:
        _log.warning("no 0-level mesh: %s", exc)
    try:
        points = level_set_points(field, centre, radius, q, level=level, count=point_count, seed=seed)
        tag = f"level_{level:.2f}"
        written.append(save_points_ply(points, out_dir / f"{tag}.ply"))
        written.append(render_points(points, out_dir / f"{tag}.png", body=body,
                                     title=f"{name}: {level:g} m level set ({len(points)} points)"))
    except RedsdfError as exc:
        _log.warning("no %g m level-set points: %s", level, exc)
    return written
