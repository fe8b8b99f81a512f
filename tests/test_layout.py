"""The design card's layering: no package imports bench, controller imports nothing of ours."""
import ast
import pathlib

ROOT = pathlib.Path(__file__).resolve().parents[1]
OURS = {"sim_plant", "controller", "drivers", "bench"}


def _imports(pkg):
    found = {}
    for path in (ROOT / pkg).rglob("*.py"):
        tree = ast.parse(path.read_text(), filename=str(path))
        for node in ast.walk(tree):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                names = [node.module]
            for n in names:
                top = n.split(".")[0]
                if top in OURS and top != pkg:
                    found.setdefault(top, []).append(path.name)
    return found


def test_nothing_imports_bench():
    for pkg in ("sim_plant", "controller", "drivers"):
        assert "bench" not in _imports(pkg), f"{pkg} imports bench"


def test_controller_is_pure():
    assert _imports("controller") == {}


# sim_plant's CAN side: the plant node and the frame-level faults it installs
CAN_SIDE = {"node.py", "faults.py"}


def test_sim_plant_physics_imports_only_drivers_from_the_can_side():
    offenders = {top: files for top, files in _imports("sim_plant").items()
                 if top != "drivers" or any(f not in CAN_SIDE for f in files)}
    assert offenders == {}


def _local_imports(pkg):
    """module name -> the modules of the same package it imports (relative or absolute)."""
    graph = {}
    for path in (ROOT / pkg).glob("*.py"):
        tree = ast.parse(path.read_text(), filename=str(path))
        deps = set()
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom):
                if node.level == 1 and node.module:
                    deps.add(node.module.split(".")[0])
                elif node.level == 1:
                    deps.update(a.name for a in node.names)
                elif node.module and node.module.startswith(pkg + "."):
                    deps.add(node.module.split(".")[1])
            elif isinstance(node, ast.Import):
                deps.update(a.name.split(".")[1] for a in node.names
                            if a.name.startswith(pkg + "."))
        graph[path.stem] = deps & {p.stem for p in (ROOT / pkg).glob("*.py")}
    return graph


def test_sim_plant_has_no_import_circle():
    """Deferred imports included: a module that imports another inside a function still depends
    on it."""
    graph = _local_imports("sim_plant")

    def reach(start):
        seen, todo = set(), list(graph[start])
        while todo:
            m = todo.pop()
            if m not in seen:
                seen.add(m)
                todo.extend(graph.get(m, ()))
        return seen
    circles = sorted(m for m in graph if m in reach(m))
    assert circles == []
