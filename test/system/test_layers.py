"""The layers hold: the numerical cores (coord_sim, coord_nn_control) never import rclpy, and
the msg_config contract imports no core, neither at import time nor inside a function."""
import ast
import json
import pkgutil
import subprocess
import sys
from pathlib import Path

import pytest

import coord_nn_control
import coord_sim
import msg_config

ROOT = Path(__file__).resolve().parents[2]
#: The ROS 2 adapters and tools around the cores: they may import rclpy.
ADAPTERS = ("coord_sim.node", "coord_nn_control.node", "coord_nn_control.composed",
            "coord_nn_control.launcher")
TOOLS = "coord_nn_control.tools"
CORES = ("coord_sim", "coord_nn_control")


def modules(package) -> list[str]:
    """Every module of ``package`` (the package itself included), by name."""
    return [package.__name__] + [m.name for m in pkgutil.walk_packages(
        package.__path__, package.__name__ + ".")]


def core_modules() -> list[str]:
    return [m for package in (coord_sim, coord_nn_control) for m in modules(package)
            if m not in ADAPTERS and m != TOOLS and not m.startswith(TOOLS + ".")]


def imported_after(names: list[str], watched: tuple[str, ...]) -> dict[str, list[str]]:
    """Import ``names`` one after another in a fresh interpreter; for each, the modules of the
    packages ``watched`` that are loaded after it (cumulative)."""
    script = (
        "import importlib, json, sys\n"
        f"names, watched = {names!r}, {watched!r}\n"
        "out = {}\n"
        "for name in names:\n"
        "    importlib.import_module(name)\n"
        "    out[name] = sorted(m for m in sys.modules\n"
        "                       if m.split('.')[0] in watched)\n"
        "print(json.dumps(out))\n")
    run = subprocess.run([sys.executable, "-c", script], cwd=ROOT, capture_output=True,
                         text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    return json.loads(run.stdout.splitlines()[-1])


def test_the_module_lists_are_complete():
    cores = core_modules()
    assert {"coord_sim.params", "coord_sim.closed_chain", "coord_nn_control.controller",
            "coord_nn_control.params", "coord_nn_control.parameter_file",
            "coord_nn_control.experiment"} <= set(cores)
    assert not set(cores) & set(ADAPTERS)
    assert not [m for m in cores if m.startswith(TOOLS)]
    assert "coord_nn_control.tools.docs" in modules(coord_nn_control)


def test_cores_never_import_rclpy():
    """Each core module, imported in a fresh interpreter (one after another: the first that
    brings rclpy in is named), leaves rclpy and every ROS message package out."""
    loaded = imported_after(core_modules(), ("rclpy", "rcl_interfaces", "std_msgs",
                                             "sensor_msgs", "geometry_msgs"))
    assert {name: ros for name, ros in loaded.items() if ros} == {}


def test_the_adapters_do_import_rclpy():
    """The check above can fail: the node module loads rclpy."""
    assert "rclpy" in imported_after(["coord_sim.node"], ("rclpy",))["coord_sim.node"]


def contract_modules() -> list[str]:
    return modules(msg_config)


def test_the_contract_imports_no_core_at_import_time():
    loaded = imported_after(contract_modules(), CORES)
    assert {name: cores for name, cores in loaded.items() if cores} == {}


@pytest.mark.parametrize("name", contract_modules())
def test_the_contract_names_no_core(name):
    """No import statement of a contract module (lazy ones in functions included) names
    coord_sim or coord_nn_control."""
    path = Path(__import__(name, fromlist=["_"]).__file__)
    found = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found += [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0:
            found.append(node.module)
    assert [m for m in found if m.split(".")[0] in CORES] == []
