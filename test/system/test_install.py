"""The package installs into a prefix laid out like colcon's and its executables run from it.

pip installs a copy of the source tree with ``--prefix``: Python packages under
``lib/pythonX.Y/site-packages``, the ament index, package.xml and parameter files under
``share/``, executables under ``lib/coord_nn_control/``.
"""
import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from ament_index_python.packages import get_package_prefix, get_package_share_directory

ROOT = Path(__file__).resolve().parents[2]
PACKAGE = "coord_nn_control"


@pytest.fixture(scope="module")
def prefix(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("install")
    src = tmp / "src"
    shutil.copytree(ROOT, src, ignore=shutil.ignore_patterns(
        ".venv", ".git", "build", "install", "log", "results", "__pycache__", "*.egg-info",
        ".pytest_cache"))
    subprocess.run([sys.executable, "-m", "pip", "install", "--quiet", "--no-deps",
                    "--no-build-isolation",
                    "--disable-pip-version-check", "--prefix", str(tmp / "prefix"), str(src)],
                   check=True, cwd=tmp, timeout=300)
    copy_numba_cache(ROOT, site_packages(tmp / "prefix"))
    return tmp / "prefix"


def copy_numba_cache(tree: Path, site: Path) -> int:
    """Copy the compiled kernels numba cached beside the source tree's modules (``cache=True``:
    ``__pycache__/*.nbi`` and ``*.nbc``, written by the tests that ran before) beside the
    installed modules, so that the installed nodes load them instead of compiling again
    (about a minute of a 2-core machine). Numba keys each entry by the SHA-256 of its source
    file's contents (and the numba version, signature and CPU): an installed module that
    differs from the tree's misses and compiles, so nothing the installed copy runs is
    anything but its own source compiled. Returns the number of files copied."""
    copied = 0
    for package in ("coord_sim", "coord_nn_control", "msg_config"):
        for cache in (tree / package).rglob("__pycache__"):
            target = site / package / cache.parent.relative_to(tree / package) / "__pycache__"
            for entry in [*cache.glob("*.nbi"), *cache.glob("*.nbc")]:
                target.mkdir(parents=True, exist_ok=True)
                shutil.copy2(entry, target / entry.name)
                copied += 1
    return copied


def site_packages(prefix: Path) -> Path:
    (path,) = prefix.glob("lib/python*/site-packages")
    return path


def installed_env(prefix: Path) -> dict[str, str]:
    """A shell of the venv (python3 on PATH) that sees only the installed package."""
    return {**os.environ, "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}",
            "PYTHONPATH": str(site_packages(prefix)), "AMENT_PREFIX_PATH": str(prefix),
            "ROS_DOMAIN_ID": str(200 + os.getpid() % 30),
            "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}


def run_installed(prefix: Path, *args: str, timeout: float = 240):
    return subprocess.run(args, env=installed_env(prefix), cwd=prefix, capture_output=True,
                          text=True, timeout=timeout)


def test_layout(prefix):
    share = prefix / "share" / PACKAGE
    assert (prefix / "share/ament_index/resource_index/packages" / PACKAGE).is_file()
    assert (share / "package.xml").is_file()
    assert (share / "params/section5.yaml").read_text() == \
        (ROOT / "msg_config/params/section5.yaml").read_text()
    scripts = sorted(p.name for p in (ROOT / "scripts").iterdir())
    assert {"simulator", "controller", "composed"} <= set(scripts)
    for name in scripts:
        exe = prefix / "lib" / PACKAGE / name
        assert exe.is_file() and os.access(exe, os.X_OK), exe
    assert (site_packages(prefix) / "msg_config/params/section5.yaml").is_file()
    for path in (share / "params", site_packages(prefix) / "msg_config/params"):
        assert (path / "fastdds_loopback.xml").read_text() == \
            (ROOT / "msg_config/params/fastdds_loopback.xml").read_text()


def test_ament_index_finds_the_package(prefix, monkeypatch):
    monkeypatch.setenv("AMENT_PREFIX_PATH", str(prefix))
    assert Path(get_package_prefix(PACKAGE)) == prefix
    assert Path(get_package_share_directory(PACKAGE)) == prefix / "share" / PACKAGE


def test_installed_modules_are_used(prefix):
    out = run_installed(prefix, sys.executable, "-c",
                        "import coord_sim.node, coord_nn_control.parameter_file as f; "
                        "print(coord_sim.node.__file__); print(f.DEFAULT_PARAMETER_FILE)")
    assert out.returncode == 0, out.stderr
    assert all(Path(line).is_relative_to(prefix) for line in out.stdout.split())


def test_installed_graph_runs_a_lockstep_case_and_stops_on_sigint(prefix):
    """The installed simulator and controller, started as ``ros2 run`` starts them (both at
    once, so that their first-run compilations, if any, overlap): the simulator's lock-step
    run of 50 steps completes and it exits 0; the controller keeps spinning and exits 0 on
    SIGINT."""
    params = prefix / "share" / PACKAGE / "params/section5.yaml"
    args = ["--ros-args", "--params-file", str(params)]
    env, log = installed_env(prefix), prefix / "controller.log"
    with log.open("w") as err:
        controller = subprocess.Popen([str(prefix / "lib" / PACKAGE / "controller"), *args],
                                      env=env, cwd=prefix, stderr=err)
    try:
        simulator = subprocess.run(
            [str(prefix / "lib" / PACKAGE / "simulator"), *args, "-p",
             "simulator:duration:=0.05"], env=env, cwd=prefix, capture_output=True, text=True,
            timeout=240)
        assert simulator.returncode == 0, simulator.stderr
        assert "run complete" in simulator.stderr
        assert controller.poll() is None, log.read_text()
        controller.send_signal(signal.SIGINT)
        assert controller.wait(10) == 0, log.read_text()
        assert "ready:" in log.read_text()
    finally:
        if controller.poll() is None:
            controller.kill()


def test_installed_simulator_rejects_invalid_parameters(prefix):
    out = run_installed(prefix, str(prefix / "lib" / PACKAGE / "simulator"), "--ros-args",
                        "-p", "mode:=bogus")
    assert out.returncode == 2
    assert "invalid parameters: mode: 'bogus'" in out.stderr


def test_installed_controller_starts_and_validates_its_parameters(prefix):
    out = run_installed(prefix, str(prefix / "lib" / PACKAGE / "controller"), "--ros-args",
                        "-p", "K_D:=[1.0, -2.0, 3.0]")
    assert out.returncode == 2
    assert "invalid parameters: K_D" in out.stderr


def test_installed_composed_graph_runs_and_exits_when_done(prefix):
    params = prefix / "share" / PACKAGE / "params/section5.yaml"
    for exe in (prefix / "lib" / PACKAGE / "composed", prefix / "bin" / "composed"):
        out = run_installed(prefix, str(exe), "--ros-args", "--params-file", str(params),
                            "-p", "simulator:duration:=0.0")
        assert out.returncode == 0, out.stderr
        assert "run complete" in out.stderr and "ready: 2 arms" in out.stderr


def test_installed_launcher_shows_its_usage(prefix):
    out = run_installed(prefix, str(prefix / "lib" / PACKAGE / "launcher"), "--help")
    assert out.returncode == 0, out.stderr
    assert "--case" in out.stdout and "--mode" in out.stdout


def test_installed_fault_relay_validates_its_arguments(prefix):
    exe = str(prefix / "lib" / PACKAGE / "fault_relay")
    usage = run_installed(prefix, exe, "--help")
    assert usage.returncode == 0 and "--drop" in usage.stdout, usage.stderr
    out = run_installed(prefix, exe, "--plant", "/plant", "--controller", "/control",
                        "--drop", "1.5")
    assert out.returncode == 2
    assert "invalid parameters: drop must be a probability" in out.stderr


#: Top-level imports of the installed modules: the declaration that covers each, in package.xml
#: (``exec_depend``) and, for what pip installs, in setup.py's install_requires.
DECLARED = {
    "rclpy": ("rclpy", None), "rcl_interfaces": ("rcl_interfaces", None),
    "builtin_interfaces": ("builtin_interfaces", None), "sensor_msgs": ("sensor_msgs", None),
    "geometry_msgs": ("geometry_msgs", None), "std_msgs": ("std_msgs", None),
    "std_srvs": ("std_srvs", None), "rosgraph_msgs": ("rosgraph_msgs", None),
    "visualization_msgs": ("visualization_msgs", None),
    "trajectory_msgs": ("trajectory_msgs", None),
    "ament_index_python": ("ament_index_python", None),
    "numpy": ("python3-numpy", "numpy"), "scipy": ("python3-scipy", "scipy"),
    "matplotlib": ("python3-matplotlib", "matplotlib"), "yaml": ("python3-yaml", "pyyaml"),
    "numba": ("python3-numba", "numba"), "mcap": ("python3-mcap-pip", "mcap"),
    "mcap_ros2": ("python3-mcap-ros2-support-pip", "mcap-ros2-support"),
}
#: Imports of the spatial cell only (imported where used): setup.py's ``spatial`` extra.
OPTIONAL = {"mujoco": "mujoco", "pinocchio": "pin", "PIL": "pillow"}


def _third_party_imports(root: Path) -> dict[str, set[str]]:
    """Top-level names imported by the modules under ``root`` (outside the standard library
    and the package itself), with the files that import them."""
    import ast
    own = {"coord_sim", "coord_nn_control", "msg_config"}
    found: dict[str, set[str]] = {}
    for path in root.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else \
                [node.module] if isinstance(node, ast.ImportFrom) and node.level == 0 else []
            for name in names:
                top = name.split(".")[0]
                if top not in own and top not in sys.stdlib_module_names:
                    found.setdefault(top, set()).add(path.name)
    return found


def test_every_import_of_the_installed_package_is_declared(prefix):
    import re
    xml = (prefix / "share" / PACKAGE / "package.xml").read_text()
    exec_depends = set(re.findall(r"<exec_depend>([^<]+)</exec_depend>", xml))
    requires = re.findall(r'"([A-Za-z0-9_.-]+)[<>=]', (ROOT / "setup.py").read_text())
    for package in ("coord_sim", "coord_nn_control", "msg_config"):
        for name, files in _third_party_imports(site_packages(prefix) / package).items():
            if name in OPTIONAL:
                assert OPTIONAL[name] in requires, f"setup.py's extras lack {OPTIONAL[name]}"
                continue
            assert name in DECLARED, f"{name} (imported by {sorted(files)}) is not declared"
            ros_key, pip_name = DECLARED[name]
            assert ros_key in exec_depends, f"package.xml lacks {ros_key} for {name}"
            assert pip_name is None or pip_name in requires, f"setup.py lacks {pip_name}"


def test_every_installed_module_imports(prefix):
    root = site_packages(prefix)
    modules = sorted(".".join(p.relative_to(root).with_suffix("").parts)
                     for package in ("coord_sim", "coord_nn_control", "msg_config")
                     for p in (root / package).rglob("*.py"))
    modules = [m.removesuffix(".__init__") for m in modules if not m.endswith("__main__")]
    out = run_installed(prefix, sys.executable, "-c",
                        "import importlib, sys\n"
                        "for name in sys.argv[1:]:\n"
                        "    m = importlib.import_module(name)\n"
                        f"    assert m.__file__.startswith({str(root)!r}), m.__file__\n",
                        *modules, timeout=120)
    assert out.returncode == 0, out.stderr


def test_launch_file_is_installed(prefix):
    import ast
    launch = prefix / "share" / PACKAGE / "launch" / "graph.launch.py"
    tree = ast.parse(launch.read_text())
    assert "generate_launch_description" in {f.name for f in tree.body
                                             if isinstance(f, ast.FunctionDef)}
    text = launch.read_text()
    assert all(f'executable="{exe}"' in text for exe in ("simulator", "controller"))
