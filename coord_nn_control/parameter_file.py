"""The strict reader of ROS 2 parameter files for the simulator and controller nodes.

:func:`read_parameter_file` checks a file as the nodes would read it, and more: every
section and name known, every value by its parameter's rules, and the rules spanning
parameters (each node's tables' :class:`~msg_config.schema.Rule` entries and the state QoS
the controller requests against the simulator's offer,
:func:`~msg_config.node_params.state_qos_mismatch`) on what each node of a namespace
reads. :data:`DEFAULT_PARAMETER_FILE` holds the Section 5 values, :data:`SCENARIO_FILES`
the file of each scenario (both written by :mod:`coord_nn_control.tools.parameter_file`).
"""
from __future__ import annotations

import difflib
from pathlib import Path
from typing import Any

import yaml

import msg_config
from coord_nn_control.params import CONTROLLER_PARAMS
from coord_sim.params import SIM_PARAMS
from coord_sim.scenario import SCENARIO_PARAMS
from msg_config.node_params import (CONTROLLER_NODE_PARAMS, SIMULATOR_NODE_PARAMS,
                                    state_qos_mismatch)
from msg_config.schema import (Param, ParameterError, ParamSet, integer_for_float,
                               namespace_prefix)

__all__ = ["DEFAULT_PARAMETER_FILE", "FILE_TABLES", "NODE_TABLES", "SCENARIO_FILES", "closest",
           "load_node_parameters", "read_parameter_file"]

DEFAULT_PARAMETER_FILE = Path(msg_config.__file__).with_name("params") / "section5.yaml"
#: The parameter file of each scenario (``scenario`` of :mod:`coord_sim.scenario`).
SCENARIO_FILES = {"planar": DEFAULT_PARAMETER_FILE,
                  "ur5-pair": DEFAULT_PARAMETER_FILE.with_name("ur5_pair.yaml")}

#: Node name -> its full parameter table (shared entries included).
NODE_TABLES: dict[str, tuple[Param, ...]] = {"simulator": SIM_PARAMS,
                                             "controller": CONTROLLER_PARAMS}

#: ROS 2's own parameters every node has (the launcher sets use_sim_time).
ROS_PARAMS: tuple[Param, ...] = (
    Param("use_sim_time", False, "ROS 2: the node's clock follows /clock"),)

#: What a parameter file may set, per node name: each node's whole table (its own settings
#: and ROS 2's included). A ``/**`` section may set what any of them reads.
FILE_TABLES: dict[str, dict[str, Param]] = {
    name: {p.name: p for p in table} for name, table in (
        ("simulator", SIM_PARAMS + SCENARIO_PARAMS + SIMULATOR_NODE_PARAMS + ROS_PARAMS),
        ("controller", CONTROLLER_PARAMS + SCENARIO_PARAMS + CONTROLLER_NODE_PARAMS
         + ROS_PARAMS),
        ("fault_relay", ROS_PARAMS))}
#: The tables of each node whose rules a file's values must keep.
RULE_TABLES: dict[str, tuple[tuple[Param, ...], ...]] = {
    "simulator": (SIM_PARAMS, SCENARIO_PARAMS, SIMULATOR_NODE_PARAMS),
    "controller": (CONTROLLER_PARAMS, SCENARIO_PARAMS, CONTROLLER_NODE_PARAMS)}
_WILDCARD = "**"

def closest(name: str, known) -> str:
    """`` (did you mean 'x'?)`` for the known name closest to ``name``, or ``""``."""
    match = difflib.get_close_matches(name, list(known), n=1, cutoff=0.6)
    return f" (did you mean {match[0]!r}?)" if match else ""


def _section_table(path: Path, key) -> dict[str, Param]:
    """The parameters section ``key`` may set: ``/**`` (or ``/ns/**``) any node's, a node's
    (``simulator``, ``/simulator``, ``/ns/simulator``) its own."""
    if not isinstance(key, str):
        raise ParameterError(f"{path}: section {key!r} is not a node name")
    node = key.strip("/").split("/")[-1]
    if node == _WILDCARD:
        return {k: p for table in FILE_TABLES.values() for k, p in table.items()}
    if node not in FILE_TABLES:
        raise ParameterError(f"{path}: unknown node section {key!r}{closest(node, FILE_TABLES)};"
                             f" the nodes are {', '.join(FILE_TABLES)} and /** (all)")
    return FILE_TABLES[node]


def _checked(path: Path, key: str, p: Param, value: Any) -> Any:
    """``value`` validated by the typing rules of the nodes: a YAML integer is no float."""
    where = f"{path}: section {key!r}: "
    ints = [value] if p.kind == "float" else value if p.kind == "float[]" and isinstance(
        value, list) else []
    if any(isinstance(v, int) and not isinstance(v, bool) for v in ints):
        raise ParameterError(where + integer_for_float(p.name))
    if p.kind in ("int", "float") and isinstance(value, str):
        try:
            float(value)
        except ValueError:
            pass
        else:
            raise ParameterError(where + f"{p.name}: {value!r} is a string in YAML (a number "
                                 f"needs a decimal point before an exponent: 1.0e9, not 1e9)")
    try:
        return p.validate(value)
    except ParameterError as exc:
        raise ParameterError(where + str(exc)) from None


def read_parameter_file(path: str | Path) -> dict[str, dict[str, Any]]:
    """Every section of a ROS 2 parameter file as ``{section: {name: value}}``, checked
    strictly: the file is a readable UTF-8 YAML mapping of node sections, each
    ``{ros__parameters: {...}}``; every section and parameter name is known (the error names
    the closest known one); every value passes its parameter's rules, with the nodes' typing
    (an integer is refused where a float is expected). Raises ParameterError, one line."""
    path = Path(path)
    if path.is_dir():
        raise ParameterError(f"parameter file {path} is a directory")
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise ParameterError(f"parameter file {path} not found") from None
    except OSError as exc:
        raise ParameterError(f"parameter file {path} cannot be read: {exc.strerror}") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ParameterError(f"parameter file {path} is not UTF-8 text (byte "
                             f"{exc.object[exc.start]:#04x} at offset {exc.start}): not a YAML "
                             f"parameter file") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        at = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        raise ParameterError(f"parameter file {path} is not valid YAML{at}: "
                             f"{getattr(exc, 'problem', None) or exc}") from None
    if data is None:
        raise ParameterError(f"parameter file {path} is empty (for the defaults leave the file "
                             f"out; to change some, give sections such as 'simulator: "
                             f"{{ros__parameters: {{duration: 2.0}}}}')")
    if not isinstance(data, dict):
        raise ParameterError(f"parameter file {path} holds a YAML {type(data).__name__}, not a "
                             f"mapping of node sections ('simulator:', 'controller:', '/**:')")
    out: dict[str, dict[str, Any]] = {}
    for key, section in data.items():
        table = _section_table(path, key)
        if not isinstance(section, dict) or set(section) != {"ros__parameters"}:
            other = sorted(map(str, section)) if isinstance(section, dict) else []
            wrong = next((k for k in other if k != "ros__parameters"), None)
            hint = f": unknown key {wrong!r}{closest(wrong, ['ros__parameters'])}" if wrong \
                else ""
            raise ParameterError(f"{path}: section {key!r} must be a mapping with the one key "
                                 f"'ros__parameters'{hint}")
        values = section["ros__parameters"] or {}
        if not isinstance(values, dict):
            raise ParameterError(f"{path}: section {key!r}: ros__parameters is a "
                                 f"{type(values).__name__}, not a mapping of parameters")
        for name in values:
            if name not in table:
                node = key.strip("/").split("/")[-1]
                what = "any node" if node == _WILDCARD else f"the {node}"
                raise ParameterError(f"{path}: section {key!r}: unknown parameter {name!r}"
                                     f"{closest(str(name), table)} (not a parameter of {what})")
        out[key] = {name: _checked(path, key, table[name], v) for name, v in values.items()}
    _check_rules(path, out)
    return out


def _namespace(key: str) -> str:
    """The namespace prefix of section ``key`` (``""`` for the root): ``/ns`` of ``/ns/node``."""
    parts = key.strip("/").split("/")
    return namespace_prefix("/".join(parts[:-1]) or None)


def _merged(data: dict[str, dict[str, Any]], node: str, prefix: str) -> dict[str, Any]:
    """What node ``node`` under namespace ``prefix`` reads from the checked sections ``data``:
    the wildcard sections, then its own."""
    merged: dict[str, Any] = {}
    for wanted in ({"/**", f"{prefix}/**"}, {f"{prefix}/{node}"}):
        for key, values in data.items():
            if "/" + key.lstrip("/") in wanted:
                merged.update(values)
    return {k: v for k, v in merged.items() if k in FILE_TABLES[node]}


def _check_rules(path: Path, data: dict[str, dict[str, Any]]) -> None:
    """Each node of each namespace the file names keeps its tables' rules (defaults for what
    the file leaves out), and the controller's requested state QoS matches the simulator's."""
    for prefix in sorted({_namespace(key) for key in data}):
        settings: dict[str, dict[str, Any]] = {}
        for node, tables in RULE_TABLES.items():
            values = _merged(data, node, prefix)
            settings[node] = {}
            for table in tables:
                own = {k: v for k, v in values.items() if k in {p.name for p in table}}
                try:
                    settings[node].update(ParamSet(table, own))
                except ParameterError as exc:
                    raise ParameterError(f"{path}: {prefix}/{node}: {exc}") from None
        mismatch = state_qos_mismatch(settings["simulator"], settings["controller"])
        if mismatch:
            raise ParameterError(f"{path}: {prefix}/controller: {mismatch} ({prefix}/simulator)")


def load_node_parameters(path: str | Path, node_name: str,
                         namespace: str | None = None) -> dict[str, Any]:
    """What a node called ``node_name`` (under ``namespace``) reads from a ROS 2 parameter
    file (checked by :func:`read_parameter_file`): the ``/**`` section (every node)
    overridden by the node's own section (a plain ``simulator:`` is ``/simulator``'s)."""
    return _merged(read_parameter_file(path), node_name, namespace_prefix(namespace))
