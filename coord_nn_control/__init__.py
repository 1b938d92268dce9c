"""coord_nn_control: adaptive neural-network control of coordinated manipulators (Section 4)."""
