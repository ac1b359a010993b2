"""The package's layout is its data flow: each stage imports only the stages before it, and no module imports
itself back through another (lazy imports inside functions included)."""

import ast
from pathlib import Path

import redsdf

ROOT = Path(redsdf.__file__).parent
SHARED = {"errors", "atomic", "validation", "parallel", "_moved"}  # plain helpers any stage may use
# What each stage may import, besides itself and the shared helpers: the stages before it.
BEFORE = {
    "geometry": set(),
    "data": {"geometry"},
    "model": {"geometry", "data"},
    "training": {"geometry", "data", "model"},
    "evaluation": {"geometry", "data", "model"},
    "fitting": {"geometry", "data", "model", "training", "evaluation"},
    "motion": {"geometry"},
    "perception": {"geometry", "data", "motion"},
    "control": {"geometry", "model"},
    "envs": {"geometry", "motion"},
    "experiments": {"geometry", "data", "model", "evaluation", "control", "envs", "motion", "perception"},
}
TOP = {"cli", "__init__"}  # the shells over everything


def _module_name(path: Path) -> str:
    parts = path.relative_to(ROOT.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports(path: Path) -> set[str]:
    """Every redsdf module ``path`` imports, at the top or inside a function."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("redsdf"):
            for alias in node.names:  # ``from redsdf.model import links`` imports the module redsdf.model.links
                candidate = f"{node.module}.{alias.name}"
                found.add(candidate if (ROOT.parent / Path(*candidate.split("."))).with_suffix(".py").exists()
                          else node.module)
        elif isinstance(node, ast.Import):
            found.update(a.name for a in node.names if a.name.startswith("redsdf."))
    return found


def _graph() -> dict[str, set[str]]:
    return {_module_name(p): _imports(p) for p in ROOT.rglob("*.py")}


def _stage(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "__init__"


def test_no_loose_stage_modules_at_the_root():
    loose = {p.stem for p in ROOT.glob("*.py")} - SHARED - TOP
    assert not loose, f"stage modules outside a stage package: {sorted(loose)}"


def test_every_stage_imports_only_the_stages_before_it():
    wrong = []
    for module, imported in _graph().items():
        stage = _stage(module)
        if stage in TOP or stage in SHARED:
            if stage in SHARED:
                wrong += [(module, i) for i in imported if _stage(i) not in SHARED]
            continue
        allowed = BEFORE[stage] | {stage} | SHARED
        wrong += [(module, i) for i in imported if _stage(i) not in allowed and i != "redsdf"]
    assert not wrong, f"imports that run up the stages: {wrong}"


def test_no_import_cycle():
    graph = _graph()
    state: dict[str, int] = {}

    def visit(module: str, path: list[str]) -> list[str] | None:
        state[module] = 1
        for nxt in sorted(graph.get(module, ())):
            if nxt not in graph or nxt == "redsdf" or _stage(nxt) == "__init__":
                continue
            if state.get(nxt) == 1:
                return path + [module, nxt]
            if nxt not in state and (cycle := visit(nxt, path + [module])):
                return cycle
        state[module] = 2
        return None

    for module in sorted(graph):
        if module not in state and (cycle := visit(module, [])):
            raise AssertionError(f"import cycle: {' -> '.join(cycle)}")


def test_old_import_paths_still_work():
    import importlib
    import warnings

    from redsdf._moved import MOVED

    for old, new in MOVED.items():
        with warnings.catch_warnings(record=True):
            warnings.simplefilter("always")
            assert importlib.import_module(old) is importlib.import_module(new)
