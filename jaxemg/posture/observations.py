"""Observation layout of the posture env (one definition, used by the env, export and docs).

Actor observation (58,), float32, SI units, in this order:

  gravity       3   gravity direction in the base frame (upright = (0, 0, -1))
  gyro          3   base angular velocity, base frame, rad/s
  leg_pos      12   leg joint angles minus the active mode's nominal pose, rad (MuJoCo order)
  leg_vel      12   leg joint velocities, rad/s
  arm_pos       6   arm joint angles J1..J6, rad
  last_action  13   previous action (12 residuals, switch channel)
  mode          1   active mode blend: 0 = stand, 1 = crouch (fractional while switching)
  target        3   target object position in the base frame, m
  stance_err    3   stance goal minus base: dx, dy in the base heading frame (m), dpsi (rad)
  target_height 1   target object height above the floor (world / footprint z), m: the quantity
                    the paper's stand/crouch rule thresholds (z_obj < 0.30 m); the grounding
                    delivers the object in the world frame, so the robot knows it directly
  stance_mode   1   h*, the stance's height mode (paper, eq. of h*): 1 = crouch iff the observed
                    target_height < crouch_below (0.30 m), else 0 = stand. The paper computes the
                    stance (x*, y*, psi*, h*) from the target and the policy acts towards it;
                    stance_err carries (x*, y*, psi*), this carries h*

Privileged critic observation (88,) = clean actor observation (58) followed by:

  lin_vel       3   base linear velocity, base frame, m/s
  height        1   base height above the floor, m
  contact       4   foot contact flags (FL, FR, RL, RR)
  foot_height   4   foot sphere bottoms above the floor, m
  dr           16   randomized parameters (see randomization.as_vector)
  push          1   1 on a control step with a push
  phase         1   step / episode_length
"""
from __future__ import annotations

ACTOR_LAYOUT: tuple[tuple[str, int], ...] = (
    ("gravity", 3), ("gyro", 3), ("leg_pos", 12), ("leg_vel", 12), ("arm_pos", 6),
    ("last_action", 13), ("mode", 1), ("target", 3), ("stance_err", 3), ("target_height", 1),
    ("stance_mode", 1),
)
PRIVILEGED_EXTRA: tuple[tuple[str, int], ...] = (
    ("lin_vel", 3), ("height", 1), ("contact", 4), ("foot_height", 4), ("dr", 16), ("push", 1), ("phase", 1),
)
ACTOR_SIZE = sum(n for _, n in ACTOR_LAYOUT)
PRIVILEGED_SIZE = ACTOR_SIZE + sum(n for _, n in PRIVILEGED_EXTRA)
ACTION_SIZE = 13
"""12 leg residuals (MuJoCo order) + 1 stand/crouch switch channel."""


def slices(layout: tuple[tuple[str, int], ...] = ACTOR_LAYOUT) -> dict[str, slice]:
    """Name -> slice into the observation vector."""
    out, i = {}, 0
    for name, n in layout:
        out[name] = slice(i, i + n)
        i += n
    return out
