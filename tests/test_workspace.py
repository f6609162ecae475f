"""The built workspace: ament layout of every node executable, and an idempotent set-up."""
from __future__ import annotations

import importlib
import os
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("rclpy")
from ament_index_python.packages import get_package_prefix  # noqa: E402

from conftest import REPO
from wavedriver_sim.graph.manifest import load as load_manifest  # noqa: E402

pytestmark = pytest.mark.graph

NODES = load_manifest().nodes



@pytest.mark.parametrize("spec", NODES, ids=lambda s: f"{s.package}/{s.executable}")
def test_node_executable_resolves_like_ros2_run_and_prints_help(spec, ros_env):
    exe = Path(get_package_prefix(spec.package)) / "lib" / spec.package / spec.executable
    assert exe.is_file() and os.access(exe, os.X_OK), exe
    out = subprocess.run([str(exe), "--help"], env=ros_env, check=False, capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.startswith(f"{spec.name}:") and "parameters:" in out.stdout


def test_cli_lists_its_subcommands():
    out = subprocess.run([str(REPO / "wavedriver"), "--help"], check=False, capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 0, out.stderr
    listed = out.stdout.split("positional arguments:")[1].split()
    at = [listed.index(sub) for sub in ("analyze", "launch", "budget", "controllers", "gui", "requirements",
                                        "trade", "wfs-noise")]
    assert at == sorted(at), listed  # the bottom package's first, then by package, alphabetical in each


def test_cli_help_imports_no_subcommand_module():
    """``wavedriver --help`` reads each subcommand's help line from its source: of the upper packages only the
    ``cli`` package faces (their docstring alone) are imported, no module."""
    code = ("import sys\nfrom wavedriver_sim.cli.main import main\ntry:\n    main(['--help'])\n"
            "except SystemExit:\n    pass\n"
            "print(sorted(m for m, mod in sys.modules.items() if m.split('.')[0] in ('wavedriver_wfs', "
            "'wavedriver_control') and m.count('.') and not hasattr(mod, '__path__')))")
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True, timeout=60)
    assert out.stdout.strip().splitlines()[-1] == "[]", out.stdout


def test_every_declared_subcommand_module_has_its_interface():
    """Each ``wavedriver.subcommands`` entry point: a module with add_arguments, run and a help line."""
    from wavedriver_sim.cli.main import subcommands

    declared = subcommands()
    assert {s.package for s in declared} == {"wavedriver_sim", "wavedriver_control", "wavedriver_wfs"}
    for sub in declared:
        mod = importlib.import_module(sub.module)
        assert callable(mod.add_arguments) and callable(mod.run), sub
        assert sub.help() and "\n" not in sub.help(), sub


def test_cli_names_no_module_of_the_upper_packages():
    text = (REPO / "src/wavedriver_sim/wavedriver_sim/cli/main.py").read_text()
    assert "wavedriver_wfs" not in text and "wavedriver_control" not in text


def test_second_setup_does_nothing_expensive():
    stamps = sorted((REPO / "install").glob(".build-*")) + sorted((REPO / ".venv").glob(".deps-*"))
    assert len(stamps) == 2, stamps
    before = [s.stat().st_mtime_ns for s in stamps]
    out = subprocess.run([str(REPO / "tools" / "setup_env.sh")], check=False, capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr
    assert "wheels up to date" in out.stderr and "workspace build up to date" in out.stderr, out.stderr
    assert [s.stat().st_mtime_ns for s in stamps] == before
