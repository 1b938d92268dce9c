"""The controller parameters select the spatial case (coord_nn_control.spatial_node): every
case the graph runs, from the launcher's overrides."""
import pytest

from coord_nn_control.params import controller_params
from coord_nn_control.spatial_loop import CASES
from coord_nn_control.spatial_node import CASE_PARAMETERS, NODE_CASES, spatial_case
from coord_sim.scenario import SCENARIO_PARAMS, scenario_params
from msg_config.schema import ParameterError


def test_the_node_runs_every_case():
    assert set(NODE_CASES) == set(CASES) and set(CASE_PARAMETERS) == set(CASES)


@pytest.mark.parametrize("case", NODE_CASES)
def test_the_launcher_overrides_select_their_case(case):
    names = {p.name for p in SCENARIO_PARAMS}
    overrides = CASE_PARAMETERS[case]
    scenario = scenario_params({"scenario": "ur5-pair",
                                **{k: v for k, v in overrides.items() if k in names}})
    p = controller_params({k: v for k, v in overrides.items() if k not in names})
    assert spatial_case(p, scenario) == case


def test_no_case_without_a_model_and_learning():
    with pytest.raises(ParameterError, match="initial_weights 'zero' with adapt false"):
        spatial_case(controller_params({"initial_weights": "zero", "adapt": False}),
                     scenario_params({"scenario": "ur5-pair"}))

