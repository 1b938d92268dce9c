"""One parameter table: the runtime set comes from ``read_only``, the rules spanning parameters
are declared beside the tables and every place that takes parameters enforces them with the
same message (the cores, ParamSet.replace of the running controller, the parameter-file
reader, check_run); the node's declare step is covered in test/node/test_node_safety.py."""
import re

import numpy as np
import pytest

from coord_nn_control.controller import RUNTIME_GAINS, build_controller
from coord_nn_control.inputs import check_run
from coord_nn_control.parameter_file import load_node_parameters, read_parameter_file
from coord_nn_control.params import CONTROLLER_PARAMS, SHARED_NAMES, controller_params
from coord_nn_control.tools.docs import RULES, TABLES, render
from coord_sim.params import SIM_PARAMS, sim_params
from msg_config.node_params import (CONTROLLER_NODE_PARAMS, INTERFACE_PARAMS,
                                    SIMULATOR_NODE_PARAMS, state_qos_mismatch)
from msg_config.schema import Param, ParameterError, ParamSet, Rule, Table, markdown_table

THREE_ARMS = {"arm_bases": [-1.3, 0.0, 1.3, 0.0, 0.0, 2.2], "elbows": [-1.0, 1.0, 1.0],
              "grasp_points": [-0.2, 0.0, 0.2, 0.0, 0.0, 0.2],
              "grasp_angles": [0.0, 3.141592653589793, -1.5707963267948966]}
#: (overrides, the rule's one message)
BROKEN = [
    ({"singular_slowdown": 30.0}, "singular_slowdown (30.0) must be below singular_hold (30.0)"),
    ({"singular_slowdown": 12.0, "singular_hold": 11.0},
     "singular_slowdown (12.0) must be below singular_hold (11.0)"),
    ({"K_I": [0.8, 0.8]}, "K_I: expected 1 or 6 values, got 2"),
    ({"desired_internal_force": [0.0] * 3}, "desired_internal_force: expected 6 values, got 3"),
    ({**THREE_ARMS}, "desired_internal_force: expected 9 values, got 6"),
    ({**THREE_ARMS, "desired_internal_force": [0.0] * 9, "K_I": [0.8] * 6},
     "K_I: expected 1 or 9 values, got 6"),
]


def test_the_runtime_set_is_what_is_not_read_only():
    assert RUNTIME_GAINS == tuple(p.name for p in CONTROLLER_PARAMS if not p.read_only)
    assert {"K_D", "reference_start"} <= set(RUNTIME_GAINS) and "nodes_D" not in RUNTIME_GAINS
    assert set(SHARED_NAMES) <= {p.name for p in SIM_PARAMS} & {p.name for p in CONTROLLER_PARAMS}


@pytest.mark.parametrize("overrides, message", BROKEN)
def test_controller_params_enforce_the_rules(overrides, message):
    with pytest.raises(ParameterError) as info:
        controller_params(overrides)
    assert str(info.value) == message


def test_rules_hold_for_what_they_allow():
    assert controller_params({"singular_hold": 0.0, "singular_slowdown": 50.0}).singular_hold == 0
    assert controller_params({"K_I": [0.5] * 6}).K_I == [0.5] * 6
    three = controller_params({**THREE_ARMS, "desired_internal_force": [0.0] * 9,
                               "K_I": [0.8] * 9})
    assert len(three.desired_internal_force) == 9
    node = ParamSet(CONTROLLER_NODE_PARAMS, {"fault_timeout": 0.0, "stale_timeout": 1.0})
    assert node.fault_timeout == 0.0
    with pytest.raises(ParameterError, match=r"^fault_timeout \(0.05\) must not be shorter "
                                             r"than stale_timeout \(0.1\)$"):
        ParamSet(CONTROLLER_NODE_PARAMS, {"fault_timeout": 0.05})


def test_the_running_controller_refuses_a_change_breaking_a_rule():
    controller, _ = build_controller(controller_params({"estimator": "gravity"}))
    params, gains = controller.params, controller.gains
    with pytest.raises(ValueError, match=r"^K_I: expected 1 or 6 values, got 3$"):
        controller.set_params(K_I=[0.1, 0.2, 0.3])
    with pytest.raises(ValueError, match=r"^desired_internal_force: expected 6 values, got 2$"):
        controller.set_params(desired_internal_force=[1.0, 2.0])
    assert controller.params is params and controller.gains is gains
    controller.set_params(K_I=[0.1] * 6)
    assert np.array_equal(controller.gains.K_I, [0.1] * 6)


def test_a_table_refuses_a_rule_on_names_it_does_not_have():
    with pytest.raises(ValueError, match=r"names \['b'\], not in its table"):
        Table((Param("a", 1.0, "a"),), (Rule(("a", "b"), "a < b", lambda v: None),))


def test_replace_keeps_the_rules():
    p = controller_params()
    with pytest.raises(ParameterError, match="must be below singular_hold"):
        p.replace(singular_hold=5.0)


def write(tmp_path, text):
    path = tmp_path / "p.yaml"
    path.write_text(text)
    return path


@pytest.mark.parametrize("text, where, message", [
    ("controller:\n  ros__parameters:\n    K_I: [0.8, 0.8]\n", "/controller",
     "K_I: expected 1 or 6 values, got 2"),
    ("/**:\n  ros__parameters:\n    arm_bases: [-1.3, 0.0, 1.3, 0.0, 0.0, 2.2]\n",
     "/controller", "desired_internal_force: expected 9 values, got 6"),
    ("/pair1/controller:\n  ros__parameters:\n    singular_slowdown: 40.0\n",
     "/pair1/controller", "singular_slowdown (40.0) must be below singular_hold (30.0)"),
    ("/pair1/**:\n  ros__parameters:\n    stale_timeout: 0.5\n"
     "/pair1/controller:\n  ros__parameters:\n    fault_timeout: 0.2\n", "/pair1/controller",
     "fault_timeout (0.2) must not be shorter than stale_timeout (0.5)"),
])
def test_the_file_reader_enforces_the_rules(tmp_path, text, where, message):
    path = write(tmp_path, text)
    with pytest.raises(ParameterError) as info:
        read_parameter_file(path)
    assert str(info.value) == f"{path}: {where}: {message}"


def test_the_file_reader_checks_what_each_node_reads(tmp_path):
    """A rule holds on the merged values: the node's section completes the wildcard one."""
    path = write(tmp_path, "/**:\n  ros__parameters:\n    arm_bases: [-1.3, 0.0, 1.3, 0.0, "
                           "0.0, 2.2]\n    elbows: [-1.0, 1.0, 1.0]\n"
                           "controller:\n  ros__parameters:\n    desired_internal_force: "
                           "[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]\n")
    assert len(load_node_parameters(path, "controller")["desired_internal_force"]) == 9
    # another namespace reads the wildcard alone: there the rule is broken
    other = write(tmp_path, path.read_text().replace("controller:", "/other/controller:")
                  .replace("/**:", "/other/**:") + "/pair1/**:\n  ros__parameters:\n"
                  "    arm_bases: [-1.3, 0.0, 1.3, 0.0, 0.0, 2.2]\n")
    with pytest.raises(ParameterError, match=r"/pair1/controller: desired_internal_force: "
                                             r"expected 9 values, got 6"):
        read_parameter_file(other)


def test_check_run_enforces_the_rules():
    sim = sim_params()
    for overrides, message in BROKEN[:4]:
        with pytest.raises(ParameterError) as info:
            check_run(sim, overrides, {"adaptive": {}})
        assert str(info.value) == f"controller (adaptive): {message}"


@pytest.mark.parametrize("offered, requested, bad", [
    ((0.02, 0.5), (0.0, 0.0), None),
    ((0.02, 0.5), (0.02, 0.5), None),
    ((0.02, 0.5), (0.1, 2.0), None),
    ((0.0, 0.0), (0.0, 0.0), None),
    ((0.02, 0.5), (0.01, 0.0), "a requested state_deadline of 0.01 s does not match the "
                               "offered 0.02 s: set state_deadline to 0 (none) or at least "
                               "the offer"),
    ((0.02, 0.5), (0.0, 0.4), "a requested liveliness_lease of 0.4 s does not match the "
                              "offered 0.5 s: set liveliness_lease to 0 (infinite) or at "
                              "least the offer"),
    ((0.0, 0.5), (0.05, 0.0), "a requested state_deadline of 0.05 s does not match the "
                              "offered 0 (none): set state_deadline to 0 (none) or at least "
                              "the offer"),
    ((0.02, 0.0), (0.0, 3.0), "a requested liveliness_lease of 3.0 s does not match the "
                              "offered 0 (infinite): set liveliness_lease to 0 (infinite) or "
                              "at least the offer"),
])
def test_state_qos_rule(offered, requested, bad):
    """The controller's request matches the simulator's offer when it is 0 or at least the
    offer (DDS: a requested deadline or lease shorter than the offered one is incompatible,
    and an offer of 0 is infinite)."""
    names = ("state_deadline", "liveliness_lease")
    assert state_qos_mismatch(dict(zip(names, offered)), dict(zip(names, requested))) == bad


def test_the_file_reader_enforces_the_state_qos_rule(tmp_path):
    ok = write(tmp_path, "controller:\n  ros__parameters:\n    state_deadline: 0.05\n")
    assert read_parameter_file(ok)["controller"] == {"state_deadline": 0.05}
    path = write(tmp_path, "simulator:\n  ros__parameters:\n    state_deadline: 0.1\n"
                           "controller:\n  ros__parameters:\n    state_deadline: 0.05\n")
    with pytest.raises(ParameterError) as info:
        read_parameter_file(path)
    assert str(info.value) == (f"{path}: /controller: a requested state_deadline of 0.05 s does "
                               f"not match the offered 0.1 s: set state_deadline to 0 (none) "
                               f"or at least the offer (/simulator)")


def test_units_and_rules_are_in_the_docs():
    table = markdown_table(TABLES["controller"], RULES["controller"])
    assert table.splitlines()[0] == "| name | type | unit | default | range | description |"
    row = next(line for line in table.splitlines() if line.startswith("| `hold_K_d` "))
    assert row.split(" | ")[2] == "N s/m, N s/m, N m s/rad"
    assert "* `K_I` has 1 or m*n values (m arms of `arm_bases`, n = 3)" in table
    page = render("<!-- table:controller_node -->\n<!-- /table -->\n")
    assert "* the controller's `state_deadline` and `liveliness_lease` are 0" in page
    assert {p.name: p.unit for p in SIM_PARAMS}["gravity"] == "m/s^2"


def test_descriptions_quote_no_measurements_or_history():
    figure = re.compile(r"\b\d+\.\d+ ?(mm|us|ms|m|rad|s|m/s|rad/s|N)\b|\b(mm|us|issue)\b"
                        r"|Section 5 (peaks|starts|runs)|\bmeasured with\b")
    tables = (SIM_PARAMS, CONTROLLER_PARAMS, SIMULATOR_NODE_PARAMS, CONTROLLER_NODE_PARAMS,
              INTERFACE_PARAMS)
    assert [(p.name, p.description) for t in tables for p in t
            if figure.search(p.description)] == []
