"""highway-env's kinematics: `Vehicle.step`, `Vehicle.clip_actions` (vehicle/kinematics.py).

A kinematic bicycle with the slip angle beta = arctan(tan(steering) / 2), integrated with
explicit Euler at the simulation step dt. A crashed vehicle's controls are overridden (no
steering, braking at -speed per second), and a pending collision impact is applied after the
position update, as highway-env does. All arrays broadcast over leading vehicle/batch axes.

The steering command is carried as its tangent (`control.steering_control`): the model reads
the steering angle only through tan(steering), so beta's cosine and sine follow from it by
algebra (cos beta = 1 / sqrt(1 + tan^2 beta)) and the velocity's direction from the heading's
cosine and sine by the angle-addition formulas. highway-env evaluates arctan, tan, cos and sin
for the same values: equal up to rounding (measured by the parity tests), at two square roots
instead of eight transcendental calls per vehicle and sub-step (with the controller).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

VEHICLE_LENGTH = 5.0  # m, `Vehicle.LENGTH`
VEHICLE_WIDTH = 2.0  # m, `Vehicle.WIDTH`
MAX_SPEED = 40.0  # m/s, `Vehicle.MAX_SPEED`
MIN_SPEED = -40.0  # m/s, `Vehicle.MIN_SPEED`


def clip_actions(tan_steering, acceleration, speed, crashed):
    """`Vehicle.clip_actions`: (tan(steering), acceleration (m/s^2)) after the overrides."""
    tan_steering = jnp.where(crashed, 0.0, tan_steering)
    acceleration = jnp.where(crashed, -1.0 * speed, acceleration)
    acceleration = jnp.where(
        speed > MAX_SPEED, jnp.minimum(acceleration, 1.0 * (MAX_SPEED - speed)),
        jnp.where(speed < MIN_SPEED, jnp.maximum(acceleration, 1.0 * (MIN_SPEED - speed)),
                  acceleration))
    return tan_steering, acceleration


def integrate(position, heading, cos_heading, sin_heading, speed, tan_steering, acceleration,
              crashed, impact, has_impact, dt: float):
    """`Vehicle.step` without the lane update (see `road.closest_lane`).

    Args:
        position: (..., 2) m; heading: (...) rad, with its cos_heading and sin_heading (...);
            speed: (...) m/s.
        tan_steering: (...) tangent of the steering angle; acceleration: (...) m/s^2: the
            controllers' commands.
        crashed: (...) bool; impact: (..., 2) m; has_impact: (...) bool.
        dt: integration step (s).

    Returns:
        (position, heading, speed, crashed) after one step; the impact is consumed.
    """
    tan_steering, acceleration = clip_actions(tan_steering, acceleration, speed, crashed)
    tan_beta = 1 / 2 * tan_steering  # beta = arctan(tan(steering) / 2)
    cos_beta = jax.lax.rsqrt(1 + tan_beta * tan_beta)
    sin_beta = tan_beta * cos_beta
    direction = jnp.stack([cos_heading * cos_beta - sin_heading * sin_beta,
                           sin_heading * cos_beta + cos_heading * sin_beta], axis=-1)
    position = position + speed[..., None] * direction * dt
    position = jnp.where(has_impact[..., None], position + impact, position)
    crashed = crashed | has_impact
    heading = heading + speed * sin_beta / (VEHICLE_LENGTH / 2) * dt
    speed = speed + acceleration * dt
    return position, heading, speed, crashed
