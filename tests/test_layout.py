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


def test_sim_plant_physics_imports_only_drivers_from_the_node():
    offenders = {top: files for top, files in _imports("sim_plant").items()
                 if top != "drivers" or any(f != "node.py" for f in files)}
    assert offenders == {}
