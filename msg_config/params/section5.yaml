# Section 5 parameters of the simulator and controller nodes (ROS 2 parameter file).
# Generated from the parameter tables by coord_nn_control.tools.parameter_file; do not edit
# by hand:  python -m coord_nn_control.tools.parameter_file msg_config/params/section5.yaml
# Usage: --ros-args --params-file section5.yaml. A node's section beats a plain
# "-p name:=value" (ROS applies wildcard assignments first): name the node, -p simulator:name:=value
/**:
  ros__parameters:
    arm_bases: [-1.3, 0.0, 1.3, 0.0]
    elbows: [-1.0, 1.0]
    link_lengths: [1.0, 1.0, 0.2]
    grasp_points: [-0.2, 0.0, 0.2, 0.0]
    grasp_angles: [0.0, 3.141592653589793]
    gravity: 9.81
    min_singular_value: 0.001
    time_step: 0.001
simulator:
  ros__parameters:
    arm_model: paper
    coriolis: christoffel
    paper_p: [4.81, 1.29, 0.05, 0.05, 1.3, 0.12, 3.62, 1.29, 0.05]
    link_masses: [2.0, 1.5, 0.5]
    link_coms: [0.5, 0.5, 0.1]
    link_inertias: [0.1667, 0.125, 0.0017]
    object_mass: 5.0
    object_inertia: 1.0
    initial_pose: [-0.3, 0.55, -0.06]
    initial_velocity: [0.0, 0.0, 0.0]
    duration: 10.0
controller:
  ros__parameters:
    trajectory_offset: [0.0, 0.75, 0.0]
    trajectory_amplitude: [-0.25, -0.25, 0.1]
    trajectory_omega: [3.141592653589793, 3.141592653589793, 3.141592653589793]
    trajectory_phase: [0.0, 0.0, -1.5707963267948966]
    reference_source: paper
    reference_start: auto
    reference_start_tolerance: [0.1, 0.1]
    reference_velocity_limit: [1.2, 0.5]
    reference_acceleration_limit: [4.0, 2.0]
    reach_margin: 0.05
    target_tolerance: [0.002, 0.01]
    desired_internal_force: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    K_D: [20.0, 20.0, 20.0]
    Lambda: [10.0, 10.0, 10.0]
    k_s: 0.0
    boundary_layer: 0.0
    K_I: [0.8]
    internal_force_law: filtered
    adapt: true
    gamma_D: 0.2
    gamma_C: 0.1
    gamma_G: 15.0
    estimator: network
    nominal_p: [4.7, 1.4, 0.04, 0.04, 1.4, 0.1, 3.4, 1.4, 0.04]
    nominal_object_mass: 4.0
    nominal_object_inertia: 0.8
    nodes_D: 200
    nodes_C: 200
    nodes_G: 200
    layout_D: grid
    layout_C: sobol
    layout_G: grid
    variance: 10.0
    variance_convention: sigma2
    box_lower: [-0.4, 0.4, -0.2]
    box_upper: [0.4, 1.1, 0.2]
    velocity_box: [1.0, 1.0, 0.5]
    centre_seed: 0
    initial_weights: nominal
    fit_ridge: 1.0e-08
    fit_samples: 1500
    object_state_source: measured
    network_input: object
    reference_arm: 1
    torque_limit: [300.0]
    torque_rate_limit: [30000.0]
    singular_slowdown: 10.0
    singular_hold: 30.0
    hold_K_p: [2000.0, 2000.0, 200.0]
    hold_K_d: [200.0, 200.0, 20.0]
    hold_gravity: initial
    hold_joint_damping: 20.0
    latch_faults: true
    adaptation_robustness: none
    sigma: 0.1
    e_modification_gain: 1.0
    weight_bound: [5.0, 2.0, 30.0]
    dead_zone: 0.01
