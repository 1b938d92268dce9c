"""Where the time goes: pyinstrument profiles of the controller step, the plant step and the
lock-step ROS graph (simulator and controller processes), and a cProfile of the composed
graph's callbacks.

    python -m benchmarks.profile [--only controller plant graph composed composed_cpu]
        [--out results/profiles] [--seconds S] [--duration D]

``composed`` needs no extra package: the composed process (:mod:`coord_nn_control.composed`)
runs in this process in lock-step for D simulated seconds (default 3) under ``cProfile``,
enabled only while its executor runs callbacks (start-up and the weight fit left out), with
the controller holding the object at its start pose as in the real-time benchmarks; it prints
the functions with the most inclusive and self time in microseconds per step (cProfile adds
its own cost to every Python call, so Python-heavy parts read several times too large; the
C calls, e.g. rmw's ``publish_raw``, less so). ``composed_cpu`` runs the same without the
profiler and gives the time per step from the first callback to the last: wall clock, CPU
time of the process (every thread) and of the executor's thread while it runs callbacks.

The other targets need ``pyinstrument`` (``.venv/bin/python -m pip install pyinstrument``;
it is not a dependency of the package). ``controller``: ``AdaptiveController.step`` at 200 nodes per
network over the recorded Section 5 measurements for S seconds (default 5); ``plant``:
``zoh_step`` likewise; ``graph``: the launcher's lock-step ``adaptive`` case of D simulated
seconds (default 5) with both node processes run under ``python -m pyinstrument``, analysed
inside their executor loops (``spin_once`` / ``spin`` /
``spin_until_future_complete``), so start-up is left out. pyinstrument
samples wall-clock stacks, so time a node spends waiting in ``rcl_wait`` shows as such.

For every target it prints, and writes to ``OUT/TARGET.txt`` and ``OUT/profiles.json``, the
functions with the most self time (time in the function itself, with the C calls it makes,
e.g. numpy's) and the most inclusive time, as percentages of the profiled time.
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

TARGETS = ("controller", "plant", "graph", "composed", "composed_cpu")


def _key(frame) -> str:
    cls = frame.class_name
    name = f"{cls}.{frame.function}" if cls else frame.function
    if "pybind11_detail" in name:                  # rclpy's C++ extension (_rclpy) methods
        name = "_rclpy(C++)." + name.rsplit(".", 1)[-1]
    path = frame.file_path_short or frame.file_path or ""
    return f"{name} ({path}:{frame.line_no})" if frame.line_no else f"{name} ({path})"


def focus_frames(root, names: tuple[str, ...]) -> list:
    """The outermost frames whose function is one of ``names`` (all of root if none)."""
    if not names:
        return [root]
    found, stack = [], [root]
    while stack:
        f = stack.pop()
        if f.function in names:
            found.append(f)
        else:
            stack.extend(c for c in f.children if not c.is_synthetic)
    return found or [root]


def summarise(frames, top: int = 15) -> dict:
    """Self and inclusive time per function under ``frames``, as % of their total."""
    total = sum(f.time for f in frames)
    self_t: dict[str, float] = {}
    incl: dict[str, float] = {}

    def walk(f, active: frozenset):
        k = _key(f)
        self_t[k] = self_t.get(k, 0.0) + f.total_self_time
        if k not in active:                       # recursion counted once
            incl[k] = incl.get(k, 0.0) + f.time
            active = active | {k}
        for c in f.children:
            if not c.is_synthetic:
                walk(c, active)

    for f in frames:
        walk(f, frozenset())

    def ranked(d):
        return [{"function": k, "seconds": v, "percent": 100.0 * v / total}
                for k, v in sorted(d.items(), key=lambda kv: -kv[1])[:top]]
    return {"profiled_s": total, "self": ranked(self_t), "inclusive": ranked(incl)}


def render(name: str, s: dict) -> str:
    lines = [f"== {name}: {s['profiled_s']:.2f} s profiled"
             + (f" ({s['note']})" if s.get("note") else "")]
    for kind in ("self", "inclusive"):
        lines.append(f"  top {kind} time:")
        lines += [f"    {r['percent']:5.1f} %  {r['function']}" for r in s[kind]]
    return "\n".join(lines)


def profile_loop(fn, seconds: float, interval: float = 2e-4):
    from pyinstrument import Profiler
    profiler = Profiler(interval=interval)
    calls, end = 0, time.perf_counter() + seconds
    profiler.start()
    while time.perf_counter() < end:
        for _ in range(50):
            fn(calls)
            calls += 1
    profiler.stop()
    return profiler.last_session, calls


def controller(seconds: float) -> dict:
    from benchmarks import build, recorded_measurements, section5
    sim, overrides = section5()
    inputs, _ = recorded_measurements(sim, overrides)
    ctrl, _ = build(sim, overrides)
    meas = [m for m, _ in inputs]
    session, calls = profile_loop(lambda i: ctrl.step(meas[i % len(meas)]), seconds)
    s = summarise(focus_frames(session.root_frame(), ("profile_loop",)))
    s["note"] = f"AdaptiveController.step at 216/200/216 nodes, {calls} calls"
    return s


def plant(seconds: float) -> dict:
    from benchmarks import recorded_measurements, section5
    from coord_sim.integrate import zoh_step
    sim, overrides = section5()
    inputs, chain = recorded_measurements(sim, overrides)
    xs = [(m.x_o, m.dx_o, tau) for m, tau in inputs]
    session, calls = profile_loop(lambda i: zoh_step(chain, *xs[i % len(xs)], sim.time_step),
                                  seconds)
    s = summarise(focus_frames(session.root_frame(), ("profile_loop",)))
    s["note"] = f"zoh_step, 2 arms, {calls} calls"
    return s


def graph(duration: float, out: Path, load: bool = False) -> dict[str, dict]:
    """The launcher's lock-step run with both nodes under pyinstrument (``load``: analyse the
    sessions an earlier run left in ``out`` instead)."""
    if load:
        return analyse_graph(out, "earlier run")
    import coord_nn_control.launcher as launcher
    from benchmarks import ros_environment
    ros_environment()
    sessions = {name: out / f"graph_{name}.pyisession" for name in launcher.NODES}
    real_popen = subprocess.Popen

    def popen(args, *a, **kw):
        module = args[2]
        name = next(n for n, m in launcher.NODES.items() if m == module)
        args = [args[0], "-m", "pyinstrument", "-i", "0.0005", "-r", "pyisession", "-o",
                str(sessions[name]), "-m", module, *args[3:]]
        return real_popen(args, *a, **kw)

    launcher.subprocess.Popen = popen
    try:
        with tempfile.TemporaryDirectory(prefix="profile_graph_") as tmp:
            code = launcher.main(["--case", "adaptive", "--duration", str(duration),
                                  "--out", tmp])
            summary = json.loads((Path(tmp) / "adaptive" / "summary.json").read_text())
    finally:
        launcher.subprocess.Popen = real_popen
    if code != 0:
        raise RuntimeError(f"launcher exited with {code}")
    for _ in range(50):                                  # written at the processes' exit
        if all(p.exists() for p in sessions.values()):
            break
        time.sleep(0.1)
    return analyse_graph(out, f"{duration:g} s simulated at "
                         f"{summary['steps_per_second']:.0f} steps/s under the profiler")


def analyse_graph(out: Path, what: str) -> dict[str, dict]:
    from pyinstrument.session import Session
    results = {}
    for name in ("simulator", "controller"):
        root = Session.load(str(out / f"graph_{name}.pyisession")).root_frame()
        s = summarise(focus_frames(root, ("spin", "spin_once", "spin_until_future_complete")))
        s["note"] = f"{name} process, lock-step, {what}; inside its executor loop"
        results[f"graph_{name}"] = s
    return results


def composed(duration: float, out: Path, profiled: bool = True) -> dict:
    """cProfile of the composed lock-step graph's callbacks, per step (see the module);
    without ``profiled`` its times per step instead."""
    import cProfile
    import pstats

    import yaml

    import msg_config.node_main as node_main
    from benchmarks import ros_environment
    from benchmarks.graph_realtime import parameter_file
    from coord_nn_control import composed as composed_main
    ros_environment()
    params = parameter_file(out, 1000.0, duration)
    data = yaml.safe_load(params.read_text())
    data["simulator"]["ros__parameters"]["mode"] = "lockstep"
    params.write_text(yaml.safe_dump(data, sort_keys=False))
    profiler = cProfile.Profile()
    real = node_main.EventsExecutor
    spun = [0.0]
    thread = [0.0]
    span: dict[str, tuple[float, float]] = {}

    class Profiled:
        """The executor with the profiler on while it spins."""

        def __init__(self, *args, **kwargs):
            self._executor = real(*args, **kwargs)

        def __getattr__(self, name):
            attr = getattr(self._executor, name)
            if not name.startswith("spin"):
                return attr

            def spin(*args, **kwargs):
                start, cpu = time.perf_counter(), time.thread_time()
                span.setdefault("first", (start, time.process_time()))
                if profiled:
                    profiler.enable()
                try:
                    return attr(*args, **kwargs)
                finally:
                    if profiled:
                        profiler.disable()
                    spun[0] += time.perf_counter() - start
                    thread[0] += time.thread_time() - cpu
                    span["last"] = (time.perf_counter(), time.process_time())
            return spin

    node_main.EventsExecutor = Profiled
    try:
        code = composed_main.main(["--ros-args", "--params-file", str(params)])
    finally:
        node_main.EventsExecutor = real
    if code != 0:
        raise RuntimeError(f"the composed graph exited with {code}")
    steps = round(duration * 1000)
    if not profiled:
        (wall0, cpu0), (wall1, cpu1) = span["first"], span["last"]
        return {"steps": steps, "wall_us_per_step": 1e6 * (wall1 - wall0) / steps,
                "process_cpu_us_per_step": 1e6 * (cpu1 - cpu0) / steps,
                "thread_cpu_us_per_step": 1e6 * thread[0] / steps,
                "note": f"composed lock-step, {steps} steps, no profiler"}
    stats = pstats.Stats(profiler).stats
    rows = [(f"{name} ({Path(file).name}:{line})", tt, ct, nc)
            for (file, line, name), (_, nc, tt, ct, _) in stats.items()]
    total = spun[0]                      # wall time in the executor, under the profiler

    def ranked(index: int, top: int = 30):
        return [{"function": row[0], "us_per_step": 1e6 * row[index] / steps,
                 "calls_per_step": row[3] / steps, "percent": 100.0 * row[index] / total}
                for row in sorted(rows, key=lambda row: -row[index])[:top]]
    return {"profiled_s": total, "steps": steps, "us_per_step": 1e6 * total / steps,
            "self": ranked(1), "inclusive": ranked(2),
            "note": f"composed lock-step, {steps} steps, cProfile inside the executor"}


def render_composed_cpu(s: dict) -> str:
    return (f"== composed_cpu ({s['note']}): per step {s['wall_us_per_step']:.0f} us wall, "
            f"{s['process_cpu_us_per_step']:.0f} us CPU of the process, "
            f"{s['thread_cpu_us_per_step']:.0f} us CPU of the executor's thread in callbacks")


def render_composed(s: dict) -> str:
    lines = [f"== composed: {s['us_per_step']:.0f} us per step in the executor under cProfile "
             f"({s['note']})"]
    for kind in ("inclusive", "self"):
        lines.append(f"  top {kind} time, us per step (calls per step):")
        lines += [f"    {r['us_per_step']:8.1f} ({r['calls_per_step']:5.2f})  {r['function']}"
                  for r in s[kind]]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.profile",
                                 description=__doc__.split("\n")[0])
    ap.add_argument("--only", nargs="+", choices=TARGETS, default=list(TARGETS))
    ap.add_argument("--out", type=Path, default=Path("results/profiles"))
    ap.add_argument("--seconds", type=float, default=5.0, help="core loops: profiled seconds")
    ap.add_argument("--duration", type=float, help="graph, composed: simulated seconds "
                    "(default 5 and 3)")
    ap.add_argument("--load", action="store_true",
                    help="graph: analyse the sessions of an earlier run in --out")
    args = ap.parse_args(argv)
    if set(args.only) - {"composed", "composed_cpu"}:
        try:
            import pyinstrument  # noqa: F401
        except ImportError:
            ap.error("needs pyinstrument: .venv/bin/python -m pip install pyinstrument")
    args.out.mkdir(parents=True, exist_ok=True)
    results = {}
    if "controller" in args.only:
        results["controller"] = controller(args.seconds)
    if "plant" in args.only:
        results["plant"] = plant(args.seconds)
    if "graph" in args.only:
        results.update(graph(args.duration or 5.0, args.out.resolve(), args.load))
    for name in ("composed", "composed_cpu"):
        if name in args.only:
            with tempfile.TemporaryDirectory(prefix="profile_composed_") as tmp:
                results[name] = composed(args.duration or 3.0, Path(tmp), name == "composed")
    renderers = {"composed": render_composed, "composed_cpu": render_composed_cpu}
    for name, s in results.items():
        text = renderers.get(name, lambda s, name=name: render(name, s))(s)
        print(text + "\n")
        (args.out / f"{name}.txt").write_text(text + "\n")
    path = args.out / "profiles.json"
    old = json.loads(path.read_text()) if path.exists() else {}
    path.write_text(json.dumps({**old, **results}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
