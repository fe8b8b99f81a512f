"""The layering: nothing imports bench except its leaf bench.schema (the config engine), which
imports nothing of ours; controller imports nothing of ours but that leaf; sim_plant imports
drivers only from its CAN side (node.py, node_frames.py and faults.py), and has no import circle."""
import ast
import pathlib

ROOT = pathlib.Path(__file__).resolve().parents[2]
OURS = {"sim_plant", "controller", "drivers", "bench"}
LEAF = "bench.schema"


def _modules(path: pathlib.Path):
    tree = ast.parse(path.read_text(), filename=str(path))
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            yield from (a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level == 0 and node.module:
                yield node.module
            elif node.level:  # relative: resolve against the file's package
                parts = list(path.relative_to(ROOT).with_suffix("").parts)[:-node.level]
                base = ".".join(parts + ([node.module] if node.module else []))
                yield base
                if not node.module:
                    yield from (f"{base}.{a.name}" for a in node.names)


def _imports(pkg, allow_leaf=True):
    """{top package: [file names]} of our packages imported from `pkg` (the leaf aside)."""
    found = {}
    for path in (ROOT / pkg).rglob("*.py"):
        for n in _modules(path):
            top = n.split(".")[0]
            if top in OURS and top != pkg and not (allow_leaf and n == LEAF):
                found.setdefault(top, []).append(path.name)
    return found


def test_nothing_imports_bench_but_its_leaf():
    for pkg in ("sim_plant", "controller", "drivers"):
        assert "bench" not in _imports(pkg), f"{pkg} imports bench (other than {LEAF})"


def test_the_leaf_imports_nothing_of_ours():
    leaf = ROOT / "bench" / "schema.py"
    ours = [n for n in _modules(leaf) if n.split(".")[0] in OURS]
    assert ours == [], f"bench/schema.py imports {ours}"
    # and importing it loads nothing of ours but bench/__init__ (a docstring)
    assert ast.parse((ROOT / "bench" / "__init__.py").read_text()).body[1:] == []


def test_the_leaf_is_used_by_every_package():
    for pkg in ("sim_plant", "controller", "drivers"):
        users = [p.name for p in (ROOT / pkg).rglob("*.py") if LEAF in set(_modules(p))]
        assert users, f"{pkg} has its own config code again"


def test_controller_is_pure():
    assert _imports("controller") == {}


# sim_plant's CAN side: the plant node, the frames it sends and the frame-level faults it installs
CAN_SIDE = {"node.py", "node_frames.py", "faults.py"}


def test_sim_plant_physics_imports_only_drivers_from_the_can_side():
    offenders = {top: files for top, files in _imports("sim_plant").items()
                 if top != "drivers" or any(f not in CAN_SIDE for f in files)}
    assert offenders == {}


def test_sim_plant_has_no_import_circle():
    """Deferred imports included: a module that imports another inside a function still depends
    on it."""
    stems = {p.stem for p in (ROOT / "sim_plant").glob("*.py")}
    graph = {p.stem: {n.split(".")[1] for n in _modules(p) if n.startswith("sim_plant.")} & stems
             for p in (ROOT / "sim_plant").glob("*.py")}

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


def test_the_checker_sees_relative_imports():
    """The checker itself: bench's own relative imports resolve to bench.* names."""
    f = ROOT / "bench" / "cli_plant.py"
    assert "bench.cli_common" in set(_modules(f)) and "bench.schema" in set(_modules(f))


def test_the_vocabulary_is_defined_once():
    """Controller names, actuators, models, bus interfaces: the leaf's, wherever they are used."""
    from bench import schema
    from controller import registry
    from drivers import bus
    from sim_plant import models, node
    assert registry.NAMES is schema.CONTROLLERS and registry.ACTUATORS is schema.STACK_ACTUATORS
    assert bus.INTERFACES is schema.BUS_INTERFACES
    assert models.MODELS is schema.PLANT_MODELS
    assert models.ACTUATORS is node.ACTUATORS is schema.PLANT_ACTUATORS


def test_main_functions_live_with_the_clis():
    """A console script's main() is a bench/cli_*.py (benchmarks: bench/perf/); the library
    modules have none."""
    found = set()
    for pkg in OURS:
        for path in (ROOT / pkg).rglob("*.py"):
            tree = ast.parse(path.read_text())
            if any(isinstance(n, ast.FunctionDef) and n.name == "main" for n in tree.body):
                found.add(path.relative_to(ROOT).as_posix())
    allowed = {f for f in found if f.startswith(("bench/cli_", "bench/perf/"))}
    assert found - allowed == set()


def test_console_scripts_point_at_cli_modules():
    import tomllib
    scripts = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["scripts"]
    for name, target in scripts.items():
        module = target.split(":")[0]
        assert module.startswith("bench.cli_"), (name, target)
