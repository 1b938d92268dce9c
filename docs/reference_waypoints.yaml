# A reference sequence for the offline runner (docs/reference.md):
#   python -m coord_nn_control.experiment --case adaptive --reference docs/reference_waypoints.yaml \
#       --out results/waypoints --path-figure docs/figures/reference_waypoints.png
# `at` is the run time (s) at which an item replaces the current source; trajectory times are
# seconds after `at`. The run starts from the Section 5 pose (0.071 m from x_od(0), so the
# paper's stamp start) and switches bumplessly from the paper to the waypoints at 0.5 s.
duration: 9.0
items:
  - at: 0.5
    trajectory:
      times: [1.2, 2.4, 3.6]
      poses: [[0.2, 0.85, 0.05], [-0.2, 0.6, -0.05], [0.1, 0.55, 0.0]]
  - at: 5.0
    target: [-0.15, 0.8, 0.1]
  - at: 7.0
    hold: true
