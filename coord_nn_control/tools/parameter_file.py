"""Writes the ROS 2 parameter file of the Section 5 values from the parameter tables.

``msg_config/params/section5.yaml`` has a ``/**`` section with the parameters both nodes read
(:data:`coord_nn_control.params.SHARED_PARAMS`) and one section per node with the rest of its
table; a test checks that the file in the repository equals the tables' defaults::

    python -m coord_nn_control.tools.parameter_file [PATH]
"""
from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

import yaml

from coord_nn_control.parameter_file import DEFAULT_PARAMETER_FILE, NODE_TABLES
from coord_nn_control.params import SHARED_PARAMS
from msg_config.schema import ParamSet

_HEADER = """\
# Section 5 parameters of the simulator and controller nodes (ROS 2 parameter file).
# Generated from the parameter tables by coord_nn_control.tools.parameter_file; do not edit
# by hand:  python -m coord_nn_control.tools.parameter_file msg_config/params/section5.yaml
# Usage: --ros-args --params-file section5.yaml. A node's section beats a plain
# "-p name:=value" (ROS applies wildcard assignments first): name the node, -p simulator:name:=value
"""


def default_parameters() -> dict[str, Any]:
    """The parameter file's content: ``{section: {"ros__parameters": {name: default}}}``."""
    shared = ParamSet(SHARED_PARAMS).as_dict()
    sections = {"/**": shared}
    for node, table in NODE_TABLES.items():
        sections[node] = {k: v for k, v in ParamSet(table).as_dict().items() if k not in shared}
    return {section: {"ros__parameters": values} for section, values in sections.items()}


def write_default_parameter_file(path: str | Path = DEFAULT_PARAMETER_FILE) -> Path:
    """Write :func:`default_parameters` as a ROS 2 parameter file; returns the path."""
    path = Path(path)
    path.write_text(_HEADER + yaml.safe_dump(default_parameters(), sort_keys=False,
                                             default_flow_style=None, width=100))
    return path


if __name__ == "__main__":
    print(write_default_parameter_file(*sys.argv[1:2]))
