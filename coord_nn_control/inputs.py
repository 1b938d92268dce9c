"""Strict inputs of the offline tools and the launcher (docs/strict_inputs.md): everything a
run needs is checked before any work, so bad input ends in one line and exit status 2, and an
interrupted run still reports what ran.

* :func:`check_run`: the run length (the ``duration`` parameter's rules, then a step budget),
  the controller parameters of every case (table, shapes, the nominal model's inertias, the
  weight fit's budget);
* :func:`output_directory`: ``--out`` created and writable;
* :class:`StopRequest`: SIGINT and SIGTERM as a flag (or a KeyboardInterrupt where it is
  safe), so a tool writes the summary of the part that ran and exits 130;
* :func:`fail`: the one-line message.
"""
from __future__ import annotations

import os
import signal
import sys
import tempfile
from pathlib import Path
from typing import Any, Mapping

from coord_nn_control.params import controller_params
from coord_sim.errors import CoordSimError
from coord_sim.params import SIM_PARAMS, build_chain, check_paper_p, per_arm
from msg_config.schema import ParameterError, ParamSet

#: Memory of one step of an offline run log (the time series and the models behind the
#: figures), bytes; measured with tracemalloc on the Section 5 adaptive case.
RUN_STEP_BYTES = 18_000
#: Wall time of one step of the offline sampled loop, s (Section 5 adaptive case, one core).
RUN_STEP_SECONDS = 1.2e-3
#: Most steps a run may have: its log must fit in memory (about 3.4 GiB) and finish in hours.
MAX_RUN_STEPS = 200_000
#: Wall time of the weight fit per sample (three families and their validation), s.
FIT_SAMPLE_SECONDS = 1.3e-3
#: Most samples of the weight fit (about 2 min, and a few hundred MB of design matrices).
MAX_FIT_SAMPLES = 100_000

EXIT_BAD_INPUT = 2
EXIT_INTERRUPTED = 130
_DURATION = next(p for p in SIM_PARAMS if p.name == "duration")


def fail(prog: str, exc: BaseException | str) -> int:
    """Print ``prog: error: message`` (one line) and return the bad-input exit status."""
    text = " ".join(str(exc).split())
    print(f"{prog}: error: {text}", file=sys.stderr, flush=True)
    return EXIT_BAD_INPUT


def _size(n_bytes: float) -> str:
    return f"{n_bytes / 2**30:.3g} GiB" if n_bytes >= 2**30 else f"{n_bytes / 2**20:.3g} MiB"


def _hours(seconds: float) -> str:
    return f"{seconds / 3600:.3g} h" if seconds >= 3600 else f"{seconds:.3g} s"


def check_duration(duration: Any, time_step: float, what: str = "duration") -> float:
    """``duration`` by the ``duration`` parameter's rules (a finite number >= 0), then within
    :data:`MAX_RUN_STEPS` steps of ``time_step``; the error gives the run's memory and time
    estimate beside the limit."""
    try:
        value = _DURATION.validate(duration)
    except ParameterError as exc:
        raise ParameterError(str(exc).replace("duration", what, 1)) from None
    steps = round(value / time_step)
    if steps > MAX_RUN_STEPS:
        raise ParameterError(
            f"{what}: {value:g} s is {steps:.3g} steps of {time_step:g} s; a run log needs about "
            f"{_size(steps * RUN_STEP_BYTES)} and {_hours(steps * RUN_STEP_SECONDS)}; the tools "
            f"accept at most {MAX_RUN_STEPS} steps ({MAX_RUN_STEPS * time_step:g} s: "
            f"{_size(MAX_RUN_STEPS * RUN_STEP_BYTES)}, "
            f"{_hours(MAX_RUN_STEPS * RUN_STEP_SECONDS)})")
    return value


def check_controller(p: ParamSet, sim: ParamSet, label: str = "controller") -> None:
    """What :func:`~coord_nn_control.controller.build_controller` would refuse, found without
    fitting: shapes per arm, the guards, the nominal model's inertias, the fit's budget."""
    from coord_nn_control.controller import SafetyConfig
    m = len(sim.arm_bases) // 2
    try:
        SafetyConfig.from_params(p)
        if p.estimator != "gravity" or p.initial_weights == "nominal":
            check_paper_p(per_arm(p, "nominal_p", 9, m), "nominal_p")
    except (ValueError, CoordSimError) as exc:
        raise ParameterError(f"{label}: {exc}") from None
    if p.estimator == "network" and p.initial_weights == "nominal" \
            and p.fit_samples > MAX_FIT_SAMPLES:
        nodes = max(p.nodes_D, p.nodes_C, p.nodes_G)
        per_sample = 1.5 * (16 * nodes + 4000)     # design matrix and models
        raise ParameterError(
            f"{label}: fit_samples {p.fit_samples} needs about "
            f"{_size(p.fit_samples * per_sample)} and {_hours(p.fit_samples * FIT_SAMPLE_SECONDS)}"
            f" for the weight fit; at most {MAX_FIT_SAMPLES} are accepted "
            f"({_size(MAX_FIT_SAMPLES * per_sample)}, "
            f"{_hours(MAX_FIT_SAMPLES * FIT_SAMPLE_SECONDS)})")


def check_run(sim: ParamSet, ctrl_overrides: Mapping[str, Any],
              cases: Mapping[str, Mapping[str, Any]], duration: Any = None) -> float:
    """Check a run of every case before any of them starts: the chain (physical checks),
    each case's controller parameters, the run length (``duration`` if given, else the
    file's). Returns the run length; raises ParameterError."""
    try:
        build_chain(sim)
    except CoordSimError as exc:
        raise ParameterError(f"simulator: {exc}") from None
    for case, overrides in cases.items():
        try:
            p = controller_params({**ctrl_overrides, **overrides})
        except ParameterError as exc:
            raise ParameterError(f"controller ({case}): {exc}") from None
        check_controller(p, sim, f"controller ({case})")
    if duration is None:
        return check_duration(sim.duration, sim.time_step, "duration")
    return check_duration(duration, sim.time_step, "--duration")


def output_directory(path: Path) -> Path:
    """``path`` created (with its parents) and checked writable by writing a file in it."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise ParameterError(f"--out {path}: exists and is not a directory")
    try:
        path.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=path):
            pass
    except OSError as exc:
        raise ParameterError(f"--out {path}: cannot write there ({exc.strerror})") from None
    if not os.access(path, os.W_OK | os.X_OK):
        raise ParameterError(f"--out {path}: not writable")
    return path


class Interrupted(KeyboardInterrupt):
    """SIGINT or SIGTERM asked the tool to stop."""


class StopRequest:
    """SIGINT and SIGTERM handlers for a tool: the first signal sets :attr:`requested` (and,
    with ``raise_at_once``, raises :class:`Interrupted` where the program is, for loops that
    keep nothing half-written); later ones are ignored, so the summary of the part that ran
    is written undisturbed. :meth:`restore` puts the previous handlers back."""

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self, raise_at_once: bool = True):
        self.requested: str | None = None
        self.raise_at_once = raise_at_once
        self._previous = {s: signal.signal(s, self._handle) for s in self.SIGNALS}

    def _handle(self, signum, frame) -> None:
        if self.requested is None:
            self.requested = signal.Signals(signum).name
            if self.raise_at_once:
                raise Interrupted(self.requested)

    def check(self) -> None:
        """Raise :class:`Interrupted` if a signal came."""
        if self.requested is not None:
            raise Interrupted(self.requested)

    def hold(self) -> None:
        """From now on signals only set the flag (while a summary is written)."""
        self.raise_at_once = False

    def restore(self) -> None:
        for s, handler in self._previous.items():
            signal.signal(s, handler)
