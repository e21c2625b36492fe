"""No import in sepn_drake runs back up the stages.

The stages, in order: config.py / files.py / task_set.py (the base) -> sim -> data ->
learning -> control (the servo a user wires into a diagram) -> experiments (the runs that
drive it) -> benchmarks; a module may import only from its own stage or an earlier one,
and no module imports itself around a circle. Every import is read with ``ast``,
function-local and ``TYPE_CHECKING`` ones included (a lazy import is still a dependency).

Run as a script (``python tests/project/test_layering.py``) to print every edge that goes up.
"""

import ast
from pathlib import Path

PACKAGE = "sepn_drake"
PACKAGE_DIR = Path(__file__).resolve().parents[2] / PACKAGE

# Stage of each top-level module or subpackage of sepn_drake. visualize.py draws the
# station's images (it reads sim's part names) for learning and control: just after sim.
STAGES = {
    "__init__": 0, "config": 0, "files": 0, "task_set": 0,
    "sim": 1,
    "visualize": 1.5,
    "data": 2,
    "learning": 3,
    "control": 4,
    "experiments": 5,
    "benchmarks": 6,
}

def module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE_DIR.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def is_module(name: str) -> bool:
    """Whether ``name`` is a module or subpackage of sepn_drake (not a name inside one)."""
    path = PACKAGE_DIR.parent.joinpath(*name.split("."))
    return path.with_suffix(".py").is_file() or (path / "__init__.py").is_file()


def imported_modules(path: Path) -> list[tuple[int, str]]:
    """(line, absolute module name) of every import in ``path``, wherever it stands."""
    return imports_in(path.read_text(), module_name(path), path.name == "__init__.py",
                      str(path))


def imports_in(source: str, name: str, is_package: bool, filename: str = "<source>"):
    """(line, absolute module name) of every import in the source of module ``name``."""
    # The package a relative import starts from: the module's own for an __init__.
    package = name.split(".") if is_package else name.split(".")[:-1]
    found = []
    for node in ast.walk(ast.parse(source, filename=filename)):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[:len(package) - (node.level - 1)]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            found.append((node.lineno, target))
            # ``from . import sim`` imports a module by the name it lists.
            found += [(node.lineno, f"{target}.{alias.name}") for alias in node.names
                      if is_module(f"{target}.{alias.name}")]
    return found


def stage_of(module: str) -> str | None:
    """The stage key of a sepn_drake module (None outside the package)."""
    parts = module.split(".")
    if parts[0] != PACKAGE:
        return None
    return parts[1] if len(parts) > 1 else "__init__"


def upward_edges() -> list[str]:
    """Every import that goes from a later stage's module up to an earlier one's."""
    bad = []
    for path in sorted(PACKAGE_DIR.rglob("*.py")):
        source_stage = stage_of(module_name(path))
        if source_stage not in STAGES:
            bad.append(f"{path}: module stage {source_stage!r} is not in STAGES; add it.")
            continue
        for line, target in imported_modules(path):
            target_stage = stage_of(target)
            if target_stage is None or target_stage not in STAGES:
                continue  # outside the package, or a name imported from a module
            if STAGES[target_stage] > STAGES[source_stage]:
                bad.append(f"{path.relative_to(PACKAGE_DIR.parent)}:{line}: {source_stage} "
                           f"imports {target} ({target_stage}, a later stage)")
    return bad


def test_the_checker_sees_relative_and_function_local_imports():
    source = ("from ..config import StationConfig\n"
              "from . import camera\n"
              "def late():\n"
              "    from ..experiments.tasks import load_tasks\n"
              "    import sepn_drake.data.shards\n")
    found = imports_in(source, "sepn_drake.sim.example", is_package=False)
    assert [stage_of(t) for _, t in found] == ["config", "sim", "sim", "experiments", "data"]
    assert (4, "sepn_drake.experiments.tasks") in found
    # The real tree: station.py's relative imports land in the package.
    resolved = {t for _, t in imported_modules(PACKAGE_DIR / "sim" / "station.py")}
    assert {"sepn_drake.config", "sepn_drake.sim.baxter_model"} <= resolved


def test_no_import_goes_up_the_stages():
    bad = upward_edges()
    assert not bad, ("imports that go up the stage order config/files -> sim -> data -> "
                     "learning -> control -> experiments -> benchmarks (move the shared name "
                     "down a stage):\n" + "\n".join(bad))


def test_the_servo_never_imports_the_runs():
    """control (the servo) imports nothing of experiments (the runs that drive it), not
    even in a function: a helper both need lives in control or below."""
    bad = [f"{path.relative_to(PACKAGE_DIR.parent)}:{line}: imports {target}"
           for path in sorted((PACKAGE_DIR / "control").rglob("*.py"))
           for line, target in imported_modules(path)
           if stage_of(target) == "experiments"]
    assert not bad, "the servo (control) imports the runs (experiments):\n" + "\n".join(bad)


def import_graph() -> dict[str, set[str]]:
    """Each sepn_drake module -> the sepn_drake modules it imports (every import)."""
    graph = {}
    for path in sorted(PACKAGE_DIR.rglob("*.py")):
        name = module_name(path)
        graph[name] = {t for _, t in imported_modules(path)
                       if stage_of(t) is not None and is_module(t) and t != name}
    return graph


def circles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The modules that import each other, directly or around a circle: every strongly
    connected group of more than one module (Tarjan's algorithm)."""
    index, low, stack, found = {}, {}, [], []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            group = []
            while not group or group[-1] != v:
                group.append(stack.pop())
            if len(group) > 1:
                found.append(sorted(group))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def test_no_modules_import_each_other():
    assert circles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    found = circles(import_graph())
    assert not found, ("modules that import each other (TYPE_CHECKING and function-local "
                       "imports count; move the shared name to its own home):\n"
                       + "\n".join(" <-> ".join(group) for group in found))


if __name__ == "__main__":
    edges = upward_edges()
    print("\n".join(edges) or "no upward imports")
    raise SystemExit(1 if edges else 0)
