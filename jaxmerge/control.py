"""highway-env's low-level controllers and meta-actions (vehicle/controller.py).

`ControlledVehicle.steering_control` (a lateral-position controller cascaded with a heading
controller), `speed_control` (proportional), `follow_road` (switch to the next lane at a lane's
end) and `MDPVehicle`'s meta-actions (FASTER / SLOWER index the target speeds from the
*current* speed; LANE_LEFT / LANE_RIGHT move the target lane when it is reachable).
Per-lane arrays `s`, `r` are (..., 9) local coordinates from `road.local_coordinates`.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from jaxmerge import road
from jaxmerge import scenario as sc

TAU_ACC = 0.6  # s
TAU_HEADING = 0.2  # s
TAU_LATERAL = 0.6  # s
TAU_PURSUIT = 0.5 * TAU_HEADING  # s
KP_A = 1 / TAU_ACC  # 1/s
KP_HEADING = 1 / TAU_HEADING  # 1/s
KP_LATERAL = 1 / TAU_LATERAL  # 1/s
MAX_STEERING_ANGLE = np.pi / 3  # rad
TAN_MAX_STEERING = float(np.tan(MAX_STEERING_ANGLE))  # as highway-env's tan of the clipped angle
HALF_LENGTH = 5.0 / 2  # m, `Vehicle.LENGTH / 2`


def select_lane(per_lane, lane):
    """Pick per-lane values (..., 9) at lane ids (...) with a one-hot mask (exact if finite)."""
    one_hot = lane[..., None] == jnp.arange(road.NUM_LANES)
    return jnp.sum(jnp.where(one_hot, per_lane, 0.0), axis=-1)


def steering_control(s_target, r_target, target_is_sine, heading, speed):
    """`ControlledVehicle.steering_control` toward the target lane's centre, as tan(steering).

    highway-env's command is the angle clip(arctan(2 tan(slip)), +-60 deg) with
    slip = arcsin(clip(y, -1, 1)); the bicycle model reads it through its tangent only
    (`kinematics`), which is clip(2 tan(slip), +-tan 60 deg) with tan(slip) = y / sqrt(1 - y^2)
    (inf at |y| = 1, clipped): the same command up to rounding, without arcsin, tan, arctan.

    Args:
        s_target, r_target: (...) local coordinates (m) on the target lane.
        target_is_sine: (...) bool, the target lane is the sine lane.
        heading: (...) rad; speed: (...) m/s.

    Returns:
        (...) tan of the steering angle.
    """
    lane_next_coords = s_target + speed * TAU_PURSUIT
    lane_future_heading = jnp.where(target_is_sine, road.sine_heading(lane_next_coords), 0.0)
    lateral_speed_command = -KP_LATERAL * r_target
    heading_command = jnp.arcsin(jnp.clip(lateral_speed_command / road.not_zero(speed), -1, 1))
    heading_ref = lane_future_heading + jnp.clip(heading_command, -np.pi / 4, np.pi / 4)
    heading_rate_command = KP_HEADING * road.wrap_to_pi(heading_ref - heading)
    sin_slip = jnp.clip(HALF_LENGTH / road.not_zero(speed) * heading_rate_command, -1, 1)
    tan_slip = sin_slip / jnp.sqrt((1 - sin_slip) * (1 + sin_slip))
    return jnp.clip(2 * tan_slip, -TAN_MAX_STEERING, TAN_MAX_STEERING)


def speed_control(target_speed, speed):
    """`ControlledVehicle.speed_control`: KP_A (target - speed), m/s^2."""
    return KP_A * (target_speed - speed)


def follow_road(target_lane, s):
    """`ControlledVehicle.follow_road`: the next lane once past the target lane's end - 2.5 m."""
    past_end = select_lane(road.after_end(s).astype(s.dtype), target_lane) > 0
    return jnp.where(past_end, jnp.asarray(road.NEXT_LANE)[target_lane], target_lane)


def speed_to_index(speed, target_speeds: tuple[float, ...]):
    """`MDPVehicle.speed_to_index`: the nearest target speed's index (round half to even)."""
    lo, hi, n = target_speeds[0], target_speeds[-1], len(target_speeds)
    x = (speed - lo) / (hi - lo)
    return jnp.clip(jnp.round(x * (n - 1)), 0, n - 1).astype(jnp.int32)


def apply_meta_action(action, target_lane, target_speed, speed, s, r,
                      target_speeds: tuple[float, ...]):
    """`MDPVehicle.act(action)`'s effect on the targets (highway-env action numbering).

    FASTER / SLOWER move the speed index from the current speed's; LANE_LEFT / LANE_RIGHT
    move the target lane by one id on its road when that lane is reachable. The caller has
    already applied `follow_road`, which `act` runs first.

    Returns:
        (target_lane, target_speed).
    """
    speeds = jnp.asarray(target_speeds, dtype=speed.dtype)
    index = speed_to_index(speed, target_speeds)
    faster = action == sc.ACTION_ID["FASTER"]
    slower = action == sc.ACTION_ID["SLOWER"]
    new_index = jnp.clip(index + jnp.where(faster, 1, -1), 0, len(target_speeds) - 1)
    target_speed = jnp.where(faster | slower, speeds[new_index], target_speed)

    left = action == sc.ACTION_ID["LANE_LEFT"]
    right = action == sc.ACTION_ID["LANE_RIGHT"]
    candidate = jnp.where(left, jnp.asarray(road.LEFT_LANE)[target_lane],
                          jnp.asarray(road.RIGHT_LANE)[target_lane])
    candidate_ok = select_lane(road.reachable(s, r).astype(s.dtype), candidate) > 0
    target_lane = jnp.where((left | right) & candidate_ok, candidate, target_lane)
    return target_lane, target_speed
