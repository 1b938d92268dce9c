"""Keeps the parameter tables of the documentation equal to the tables they document.

    python -m coord_nn_control.tools.docs [PAGE ...]   # rewrite the tables (default: docs/*.md)

Each table sits between ``<!-- table:NAME -->`` and ``<!-- /table -->``; a test fails when the
page and the tables disagree.
"""
from __future__ import annotations

import re
import sys
from pathlib import Path

from coord_nn_control.params import CONTROLLER_PARAMS, SHARED_NAMES
from coord_sim.params import SIM_PARAMS
from coord_sim.scenario import SCENARIO_PARAMS
from msg_config.node_params import (CONTROLLER_NODE_PARAMS, INTERFACE_PARAMS, STATE_QOS_RULE,
                                    SIMULATOR_NODE_PARAMS)
from msg_config.schema import markdown_table, rules_of

#: Block name -> the table it shows.
TABLES: dict[str, tuple] = {
    "shared": tuple(p for p in SIM_PARAMS if p.name in SHARED_NAMES),
    "simulator": tuple(p for p in SIM_PARAMS if p.name not in SHARED_NAMES),
    "controller": tuple(p for p in CONTROLLER_PARAMS if p.name not in SHARED_NAMES),
    "simulator_node": SIMULATOR_NODE_PARAMS,
    "controller_node": CONTROLLER_NODE_PARAMS,
    "interface": INTERFACE_PARAMS,
    "scenario": SCENARIO_PARAMS,
}
#: Block name -> the rules listed under its table: the tables' own and the one between the
#: two nodes' state QoS.
RULES: dict[str, tuple[str, ...]] = {
    "controller": tuple(r.text for r in rules_of(CONTROLLER_PARAMS)),
    "controller_node": tuple(r.text for r in rules_of(CONTROLLER_NODE_PARAMS))
    + (STATE_QOS_RULE,),
    "scenario": tuple(r.text for r in rules_of(SCENARIO_PARAMS)),
}
_BLOCK = re.compile(r"(<!-- table:(\w+) -->\n)(.*?)(<!-- /table -->)", re.S)


def render(text: str) -> str:
    """``text`` with every table block regenerated."""
    return _BLOCK.sub(lambda m: m.group(1) + markdown_table(TABLES[m.group(2)],
                                                            RULES.get(m.group(2), ()))
                      + "\n" + m.group(4), text)


def blocks(text: str) -> list[str]:
    """Names of the table blocks in ``text``."""
    return [m.group(2) for m in _BLOCK.finditer(text)]


if __name__ == "__main__":
    for path in map(Path, sys.argv[1:]) if len(sys.argv) > 1 else Path("docs").glob("*.md"):
        path.write_text(render(path.read_text()))
