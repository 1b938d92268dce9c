"""Cells the tests share beside the paper's two-arm default."""
import numpy as np

#: Three planar arms around one object (the simulator's shared geometry parameters).
THREE_ARMS = {"arm_bases": [-1.3, 0.0, 1.3, 0.0, 0.0, 2.2], "elbows": [-1.0, 1.0, 1.0],
              "grasp_points": [-0.2, 0.0, 0.2, 0.0, 0.0, 0.15],
              "grasp_angles": [0.0, np.pi, np.pi / 2]}
