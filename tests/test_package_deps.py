"""Every package declares what its modules import, dependencies point one way, constants live once.

Reads the source (imports by AST, package.xml by XML, setup.py by AST), so a new import that is
not declared, an import of an upper package from a lower one, or an import circle fails here.
"""
from __future__ import annotations

import ast
import importlib.metadata
import re
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from conftest import REPO

pytestmark = pytest.mark.graph

SRC = REPO / "src"
PYTHON_PACKAGES = ("wavedriver_sim", "wavedriver_wfs", "wavedriver_control")
# What each package may import from the workspace: msgs <- sim <- wfs, sim <- control.
ALLOWED_WORKSPACE_DEPS = {
    "wavedriver_sim": {"wavedriver_msgs"},
    "wavedriver_wfs": {"wavedriver_msgs", "wavedriver_sim"},
    "wavedriver_control": {"wavedriver_msgs", "wavedriver_sim"},
}
# Third-party imports with a rosdep key (ros/rosdistro rosdep/python.yaml): import name -> key.
ROSDEP_KEYS = {
    "numpy": "python3-numpy", "scipy": "python3-scipy", "yaml": "python3-yaml",
    "matplotlib": "python3-matplotlib", "tornado": "python3-tornado", "tqdm": "python3-tqdm",
    "ruamel": "python3-ruamel.yaml", "control": "python-control-pip", "rosbags": "python3-rosbags-pip",
    "mcap_ros2": "mcap-ros2-support", "torch": "python3-torch",
}
# Import names whose pip distribution is not installed here to be looked up (optional extras).
PIP_NAMES = {"torch": "torch", "rule4ml": "rule4ml", "aotpy": "aotpy"}
# Modules that need another distribution than their top-level name's: module -> distribution.
IMPLIED = {"dask.distributed": "distributed"}
# rclpy.experimental.EventsExecutor is in Jazzy from rclpy 7.1.4 (backport ros2/rclpy#1435).
RCLPY_EVENTS_EXECUTOR_MIN = (7, 1, 4)
EVENTS_EXECUTOR_MIN = "7.1.4"


def normalise(name: str) -> str:
    """A distribution or requirement name in PEP 503 form."""
    return re.sub(r"[-_.]+", "-", name).lower()


def modules(package: str) -> list[Path]:
    return sorted((SRC / package / package).rglob("*.py"))


def module_name(package: str, path: Path) -> str:
    parts = path.relative_to(SRC / package).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imports(package: str, path: Path) -> set[str]:
    """Every absolute module an import statement of ``path`` names (function-level imports included)."""
    found = set()
    this = module_name(package, path)
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:  # relative: resolve against this module's package
                base = this.split(".") if path.name == "__init__.py" else this.split(".")[:-1]
                base = base[:len(base) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            found.add(target)
            found.update(f"{target}.{alias.name}" for alias in node.names)  # from pkg import submodule
    return found


def top_level_imports(package: str) -> dict[str, set[str]]:
    """Top-level import name -> the package's files importing it (stdlib and the package itself left out)."""
    out: dict[str, set[str]] = {}
    for path in modules(package):
        for name in imports(package, path):
            top = name.split(".")[0]
            if top and top != package and top not in sys.stdlib_module_names:
                out.setdefault(top, set()).add(str(path.relative_to(SRC / package / package)))
    return out


def runtime_depends(package: str) -> dict[str, ET.Element]:
    """package.xml <depend> and <exec_depend> entries by name."""
    root = ET.parse(SRC / package / "package.xml").getroot()
    return {e.text.strip(): e for tag in ("depend", "exec_depend") for e in root.iter(tag)}


def setup_requirements(package: str) -> dict[str, set[str]]:
    """setup.py install_requires ('' key) and extras_require (per extra) as normalised distribution names."""
    tree = ast.parse((SRC / package / "setup.py").read_text())
    call = next(n for n in ast.walk(tree) if isinstance(n, ast.Call) and getattr(n.func, "id", "") == "setup")
    kw = {k.arg: ast.literal_eval(k.value) for k in call.keywords if k.arg in ("install_requires", "extras_require")}
    names = lambda reqs: {normalise(re.split(r"[\s<>=!~;\[]", r, maxsplit=1)[0]) for r in reqs}  # noqa: E731
    return {"": names(kw.get("install_requires", [])),
            **{extra: names(reqs) for extra, reqs in kw.get("extras_require", {}).items()}}


def ament_packages() -> set[str]:
    """Names of the ROS packages installed here (ament index) and in the workspace."""
    from ament_index_python.packages import get_packages_with_prefixes

    return set(get_packages_with_prefixes()) | {p.parent.name for p in SRC.glob("*/package.xml")}


@pytest.mark.parametrize("package", PYTHON_PACKAGES)
def test_every_import_is_declared(package):
    pytest.importorskip("ament_index_python")
    ros = ament_packages()
    declared = runtime_depends(package)
    required = set().union(*setup_requirements(package).values())
    distributions = importlib.metadata.packages_distributions()
    missing = []
    for module, dist in IMPLIED.items():
        users = [str(p.relative_to(SRC / package / package)) for p in modules(package) if module in imports(package, p)]
        if users and normalise(dist) not in required:
            missing.append(f"{module} (imported by {', '.join(users[:3])}) needs {dist} in setup.py install_requires")
    for name, files in sorted(top_level_imports(package).items()):
        where = ", ".join(sorted(files)[:3])
        if name in ros:
            if name not in declared:
                missing.append(f"{name} (ROS package; imported by {where}): add <depend>{name}</depend>")
            continue
        key = ROSDEP_KEYS.get(name)
        dists = {normalise(d) for d in distributions.get(name, [])} | (
            {normalise(PIP_NAMES[name])} if name in PIP_NAMES else set())
        if key in declared or dists & required:
            continue
        missing.append(f"{name} (imported by {where}): declare rosdep key {key!r} in package.xml"
                       if key else f"{name} (imported by {where}): add its distribution "
                       f"{sorted(dists) or '?'} to setup.py install_requires/extras_require")
    assert not missing, f"{package}: undeclared runtime dependencies:\n  " + "\n  ".join(missing)


@pytest.mark.parametrize("package", PYTHON_PACKAGES)
def test_dependencies_point_one_way(package):
    workspace = {p.parent.name for p in SRC.glob("*/package.xml")}
    used = set(top_level_imports(package)) & workspace
    extra = used - ALLOWED_WORKSPACE_DEPS[package]
    assert not extra, f"{package} imports {sorted(extra)}"
    declared = set(runtime_depends(package)) & workspace
    assert declared <= ALLOWED_WORKSPACE_DEPS[package], f"{package}/package.xml declares {sorted(declared)}"


@pytest.mark.parametrize("package", PYTHON_PACKAGES)
def test_no_import_circle_inside_a_package(package):
    """No module reaches itself through the package's own imports (function-level ones included)."""
    names = {module_name(package, p): p for p in modules(package)}
    graph = {m: {n for n in imports(package, p) if n in names and n != m} for m, p in names.items()}
    state: dict[str, int] = {}
    circles: list[list[str]] = []

    def visit(m: str, stack: list[str]) -> None:
        state[m] = 1
        stack.append(m)
        for n in sorted(graph[m]):
            if state.get(n) == 1:
                circles.append(stack[stack.index(n):] + [n])
            elif n not in state:
                visit(n, stack)
        stack.pop()
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m, [])
    assert not circles, "import circles: " + "; ".join(" -> ".join(c) for c in circles)


def test_cli_of_the_bottom_package_names_no_upper_module():
    text = (SRC / "wavedriver_sim/wavedriver_sim/cli/main.py").read_text()
    assert "wavedriver_wfs" not in text and "wavedriver_control" not in text


@pytest.mark.parametrize("package", PYTHON_PACKAGES)
def test_rclpy_is_new_enough_for_the_events_executor(package):
    rclpy = runtime_depends(package).get("rclpy")
    assert rclpy is not None and rclpy.get("version_gte") == EVENTS_EXECUTOR_MIN, package


def test_installed_rclpy_has_the_events_executor():
    pytest.importorskip("rclpy")
    from rclpy.experimental import EventsExecutor  # noqa: F401

    version = tuple(int(v) for v in importlib.metadata.version("rclpy").split(".")[:3])
    assert version >= RCLPY_EVENTS_EXECUTOR_MIN


# The layers inside each package, lowest first: a module imports modules of its own layer or of lower ones.
# Top-level modules ("") are small utilities every layer may use.  Layers of one rank are peers that do not
# import each other, except the ones in PEERS (a lantern is a sensor built from the sensors' parts).
LAYERS = {
    "wavedriver_sim": {"": 0, "physics": 1, "graph": 2, "bag": 3, "batch": 4, "cli": 5},
    "wavedriver_wfs": {"": 0, "sensors": 1, "lantern": 1, "calibration": 2, "nodes": 3, "studies": 3, "cli": 4},
    "wavedriver_control": {"": 0, "model": 1, "controllers": 2, "nodes": 3, "studies": 3, "cli": 4},
}
PEERS = {frozenset({"sensors", "lantern"})}
# What each layer of the upper packages may take from wavedriver_sim's layers.
_SIM_FOR_LIBRARIES = frozenset({"", "physics"})
_SIM_FOR_NODES = frozenset({"", "physics", "graph"})
_SIM_FOR_STUDIES = frozenset({"", "physics", "graph", "bag", "batch"})
SIM_LAYERS_FOR = {
    "wavedriver_wfs": {"": _SIM_FOR_LIBRARIES, "sensors": _SIM_FOR_LIBRARIES, "lantern": _SIM_FOR_LIBRARIES,
                       "calibration": _SIM_FOR_LIBRARIES, "nodes": _SIM_FOR_NODES, "studies": _SIM_FOR_STUDIES,
                       "cli": _SIM_FOR_STUDIES},
    "wavedriver_control": {"": _SIM_FOR_LIBRARIES, "model": _SIM_FOR_LIBRARIES, "controllers": _SIM_FOR_LIBRARIES,
                           "nodes": _SIM_FOR_NODES, "studies": _SIM_FOR_STUDIES, "cli": _SIM_FOR_STUDIES},
}


def layer(module: str) -> tuple[str, str]:
    """(package, layer) of a dotted module name; layer '' for the package's top-level modules."""
    parts = module.split(".")
    package = parts[0]
    sub = parts[1] if len(parts) > 1 and parts[1] in LAYERS.get(package, {}) else ""
    return package, sub


def upward(source: str, target: str) -> str | None:
    """Why ``source`` may not import ``target`` (both dotted module names), or None if it may."""
    (sp, sl), (tp, tl) = layer(source), layer(target)
    if tp not in LAYERS:
        return None
    if sp == tp:
        rank = LAYERS[sp]
        if rank[tl] > rank[sl] or (rank[tl] == rank[sl] and tl != sl and frozenset({sl, tl}) not in PEERS):
            return f"{source} ({sp}/{sl or 'top'}) imports {target} ({tl or 'top'})"
        return None
    if tp == "wavedriver_sim" and sp in SIM_LAYERS_FOR and tl not in SIM_LAYERS_FOR[sp][sl]:
        return f"{source} ({sp}/{sl or 'top'}) imports {target} (wavedriver_sim/{tl or 'top'})"
    return None


def upward_imports(package: str, sources: dict[str, str] | None = None) -> list[str]:
    """Every import of ``package`` that points up its layers or into a layer of wavedriver_sim it may not use.
    ``sources``: module name -> source text to check instead of the package's files."""
    found = []
    items = sources.items() if sources is not None else (
        (module_name(package, p), p) for p in modules(package))
    for module, source in items:
        if isinstance(source, Path):
            names = imports(package, source)
        else:
            names = set()
            for node in ast.walk(ast.parse(source)):
                if isinstance(node, ast.ImportFrom) and node.module:
                    names |= {node.module} | {f"{node.module}.{a.name}" for a in node.names}
                elif isinstance(node, ast.Import):
                    names |= {a.name for a in node.names}
        for target in sorted(names):
            why = upward(module, target)
            if why and target.rpartition(".")[0] not in names:  # `from m import name`: report m once
                found.append(why)
    return found


@pytest.mark.parametrize("package", PYTHON_PACKAGES)
def test_imports_point_down_the_layers(package):
    assert set(LAYERS[package]) - {""} <= {p.name for p in (SRC / package / package).iterdir() if p.is_dir()}
    found = upward_imports(package)
    assert not found, "imports that point up the layers:\n  " + "\n  ".join(found)


@pytest.mark.parametrize("module, source", [
    ("wavedriver_sim.graph.scenario", "from wavedriver_sim.bag.read import read_bag"),
    ("wavedriver_sim.physics.psd", "import wavedriver_sim.cli.main"),
    ("wavedriver_sim.bag.analysis", "from wavedriver_sim.batch import sweep"),
    ("wavedriver_wfs.sensors.zwfs", "from wavedriver_wfs.studies.noise import run_noise_study"),
    ("wavedriver_wfs.nodes.lgs_wfs", "from wavedriver_wfs.studies import trade_lgs"),
    ("wavedriver_control.model.budget", "from wavedriver_sim.bag.analysis import analyse"),
])
def test_a_planted_upward_import_is_found(module, source):
    assert upward_imports(module.split(".")[0], {module: source}), (module, source)


# Files still holding their own copy of a shared constant (their owners move them to conventions).
def _value(node: ast.expr) -> float | None:
    """Numeric value of a constant expression of numbers, + - * /; None otherwise."""
    if isinstance(node, ast.Constant) and isinstance(node.value, (int, float)):
        return float(node.value)
    if isinstance(node, ast.BinOp) and isinstance(node.op, (ast.Add, ast.Sub, ast.Mult, ast.Div)):
        a, b = _value(node.left), _value(node.right)
        if a is None or b is None or (isinstance(node.op, ast.Div) and b == 0):
            return None
        return {ast.Add: a + b, ast.Sub: a - b, ast.Mult: a * b, ast.Div: a / b if b else 0.0}[type(node.op)]
    return None


def test_shared_constants_are_defined_once():
    """sigma_10 (10 pm) and the band edge (1/600 Hz) as module constants only in wavedriver_sim.physics.conventions."""
    from wavedriver_sim.physics.conventions import BAND_MIN_HZ, SIGMA_10_M

    copies = []
    for package in PYTHON_PACKAGES:
        for path in modules(package):
            rel = str(path.relative_to(SRC / package))
            if rel == "wavedriver_sim/physics/conventions.py":
                continue
            for node in ast.parse(path.read_text()).body:
                if isinstance(node, (ast.Assign, ast.AnnAssign)) and node.value is not None:
                    v = _value(node.value)
                    if v is not None and any(abs(v - c) <= 1e-12 * c for c in (BAND_MIN_HZ, SIGMA_10_M)):
                        copies.append(f"{package}/{rel}:{node.lineno}")
    assert not copies, f"import them from wavedriver_sim.physics.conventions instead: {copies}"
