"""The controller parameters select the spatial case (coord_nn_control.spatial_node): every
case the graph runs, from the launcher's overrides."""
import pytest

from coord_nn_control.params import controller_params
from coord_nn_control.spatial_loop import CASES
from coord_nn_control.spatial_node import CASE_PARAMETERS, NODE_CASES, spatial_case
from msg_config.schema import ParameterError


@pytest.mark.parametrize("case", NODE_CASES)
def test_the_launcher_overrides_select_their_case(case):
    assert case in CASES
    assert spatial_case(controller_params(CASE_PARAMETERS[case])) == case


def test_no_case_without_a_model_and_learning():
    with pytest.raises(ParameterError, match="initial_weights 'zero' with adapt false"):
        spatial_case(controller_params({"initial_weights": "zero", "adapt": False}))

