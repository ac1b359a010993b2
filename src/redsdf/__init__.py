"""redsdf: regularized deep signed distance fields of bodies, at any scale (Liu et al., IROS 2022).

    model = redsdf.load("runs/table")
    d, grad = model.distance(x)        # x (N, 3) metres; q (dof,) for articulated bodies
"""

from redsdf import _moved
from redsdf.model.checkpoint import load

_moved.install()

__version__ = "0.1.0"
__all__ = ["__version__", "load"]
