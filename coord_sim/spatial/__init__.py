"""Spatial closed chains: 6-DOF arms from URDF holding one box in 3-D.

``cell`` describes the scene (arms, bases, grasps, box) without any engine; ``mujoco_plant``
simulates it with MuJoCo, ``pinocchio_chain`` is the independent object-space model of
eqs (14)-(21) built from Pinocchio, ``arm_kinematics`` the kinematics interface the controller
uses. The engines are imported lazily inside these modules' functions and classes.
"""
