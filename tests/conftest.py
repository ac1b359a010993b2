"""Shared fixtures: analytic bodies with known distances, and tiny configurations that run in seconds."""

import numpy as np
import pytest
import torch
import trimesh

from redsdf.geometry.bodies import Body

torch.set_num_threads(1)  # the suite runs on 2 shared cores; one thread per test process is steadier


@pytest.fixture(scope="session")
def sphere_body() -> Body:
    return Body("sphere", (trimesh.creation.icosphere(subdivisions=4, radius=0.3),))


@pytest.fixture(scope="session")
def box_body() -> Body:
    return Body("box", (trimesh.creation.box(extents=(0.4, 0.2, 0.1)),))


def assert_imports_none(modules: tuple[str, ...], forbidden: tuple[str, ...]) -> None:
    """Importing ``modules`` in a fresh interpreter loads none of ``forbidden`` (the layering of the package)."""
    import subprocess
    import sys

    code = (f"import sys; import {', '.join(modules)}; "
            f"print([m for m in {forbidden!r} if m in sys.modules])")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]", f"importing {modules} loaded {out.strip()}"


def assert_close(actual, expected, atol, what=""):
    """assert_allclose that reports the largest difference and where it is."""
    actual, expected = np.asarray(actual), np.asarray(expected)
    diff = np.abs(actual - expected)
    worst = np.unravel_index(np.argmax(diff), diff.shape) if diff.size else ()
    assert diff.size == 0 or diff.max() <= atol, (
        f"{what}: max difference {diff.max():.3g} > {atol:.3g} at {worst}: {actual[worst]} vs {expected[worst]}")


def markdown_rows(table: str) -> dict[str, list[str]]:
    """A markdown table with a header row, a rule and rows of "| name | cell | ... |" as {name: [cells]}."""
    rows = {}
    for line in table.strip().splitlines()[2:]:
        name, *cells = [cell.strip() for cell in line.strip().strip("|").split("|")]
        rows[name] = cells
    return rows


# A planar two-link arm of boxes on a base block: link "upper" turns about z at the base's top, link "fore"
# about z at the upper link's tip, 0.1 m lower. With the elbow bent back (near pi) the fore link swings into
# the base column, a collision between links that are not adjacent; the distances are known in closed form.
TWO_LINK_URDF = """<?xml version="1.0"?>
<robot name="two_link">
  <link name="base"><visual><origin xyz="0 0 0.25"/><geometry><box size="0.2 0.2 0.5"/></geometry></visual></link>
  <link name="upper"><visual><origin xyz="0.25 0 0.05"/><geometry><box size="0.5 0.1 0.1"/></geometry></visual></link>
  <link name="fore"><visual><origin xyz="0.25 0 0.05"/><geometry><box size="0.5 0.08 0.08"/></geometry></visual></link>
  <link name="tip"/>
  <joint name="shoulder" type="revolute"><parent link="base"/><child link="upper"/><origin xyz="0 0 0.5"/>
    <axis xyz="0 0 1"/><limit lower="-3.0" upper="3.0" effort="1" velocity="1"/></joint>
  <joint name="elbow" type="revolute"><parent link="upper"/><child link="fore"/><origin xyz="0.5 0 -0.1"/>
    <axis xyz="0 0 1"/><limit lower="-3.1" upper="3.1" effort="1" velocity="1"/></joint>
  <joint name="tool" type="fixed"><parent link="fore"/><child link="tip"/><origin xyz="0.5 0 0"/></joint>
</robot>
"""


@pytest.fixture
def two_link_urdf(tmp_path):
    path = tmp_path / "two_link.urdf"
    path.write_text(TWO_LINK_URDF)
    return path
