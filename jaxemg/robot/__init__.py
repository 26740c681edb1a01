"""The robot: Go2 + 6-DoF arm parameter tables, the MuJoCo model built from them, nominal poses,
frames and transforms, arm kinematics and the paper's stance rule (the bottom layer above the
base modules; imports nothing of jaxemg but them).

Modules:
  go2_params.py, arm_params.py  parameter tables (kinematics, masses, inertias, joint ranges,
                                torque limits)
  builder.py                    the MuJoCo model from the tables (mujoco.MjSpec)
  poses.py                      stand / crouch / home poses, base heights, trimmed PD targets
  joint_order.py                MuJoCo order (FL, FR, RL, RR) <-> Unitree SDK order (FR, FL, RR, RL)
  transforms.py                 quaternions (wxyz), rotations, yaw (JAX)
  arm_kinematics.py             batched arm + wrist-camera FK and damped-least-squares IK (JAX)
  stance.py                     footprint frame, stance (x*, y*, psi*, h*), arm reachability
"""
