"""The grasp maps of eq (9) in plain numpy, the yardstick of the compiled
:func:`coord_sim.kernels.grasp_maps` the controller uses."""
import numpy as np


def grasp_maps(J_o_stacked: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(J_o^T)^+ = J_o (J_o^T J_o)^-1`` (mn x n) and ``I - (J_o^T)^+ J_o^T`` (eq 9)."""
    J = J_o_stacked
    pinv_T = J @ np.linalg.inv(J.T @ J)
    return pinv_T, np.eye(J.shape[0]) - pinv_T @ J.T
