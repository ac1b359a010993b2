"""Old import paths of modules that moved into the stage packages, kept working with a DeprecationWarning."""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.util
import sys
import warnings

MOVED = {
    "redsdf.surface": "redsdf.data.surface",
    "redsdf.augment": "redsdf.data.augment",
    "redsdf.dataset": "redsdf.data.dataset",
    "redsdf.generate": "redsdf.data.generate",
    "redsdf.loss": "redsdf.training.loss",
    "redsdf.train": "redsdf.training.train",
    "redsdf.evaluate": "redsdf.evaluation.evaluate",
    "redsdf.pictures": "redsdf.evaluation.pictures",
    "redsdf.bench": "redsdf.evaluation.bench",
    "redsdf.fit": "redsdf.fitting.fit",
    "redsdf.fit_links": "redsdf.fitting.links",
    "redsdf.compare": "redsdf.fitting.compare",
}


class _MovedModules(importlib.abc.MetaPathFinder, importlib.abc.Loader):
    """Answers an old name with the module at its new place (the same module object, so state is shared)."""

    def find_spec(self, name, path=None, target=None):
        return importlib.util.spec_from_loader(name, self) if name in MOVED else None

    def create_module(self, spec):
        warnings.warn(f"{spec.name} moved to {MOVED[spec.name]}; import it from there", DeprecationWarning,
                      stacklevel=2)
        return importlib.import_module(MOVED[spec.name])

    def exec_module(self, module) -> None:
        pass  # already executed under its new name


def install() -> None:
    """Put the finder on sys.meta_path once."""
    if not any(isinstance(finder, _MovedModules) for finder in sys.meta_path):
        sys.meta_path.append(_MovedModules())
