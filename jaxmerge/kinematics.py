"""highway-env's kinematics: `Vehicle.step`, `Vehicle.clip_actions` (vehicle/kinematics.py).

A kinematic bicycle with the slip angle beta = arctan(tan(steering) / 2), integrated with
explicit Euler at the simulation step dt. A crashed vehicle's controls are overridden (no
steering, braking at -speed per second), and a pending collision impact is applied after the
position update, as highway-env does. All arrays broadcast over leading vehicle/batch axes.
"""

from __future__ import annotations

import jax.numpy as jnp

VEHICLE_LENGTH = 5.0  # m, `Vehicle.LENGTH`
VEHICLE_WIDTH = 2.0  # m, `Vehicle.WIDTH`
MAX_SPEED = 40.0  # m/s, `Vehicle.MAX_SPEED`
MIN_SPEED = -40.0  # m/s, `Vehicle.MIN_SPEED`


def clip_actions(steering, acceleration, speed, crashed):
    """`Vehicle.clip_actions`: (steering (rad), acceleration (m/s^2)) after the overrides."""
    steering = jnp.where(crashed, 0.0, steering)
    acceleration = jnp.where(crashed, -1.0 * speed, acceleration)
    acceleration = jnp.where(
        speed > MAX_SPEED, jnp.minimum(acceleration, 1.0 * (MAX_SPEED - speed)),
        jnp.where(speed < MIN_SPEED, jnp.maximum(acceleration, 1.0 * (MIN_SPEED - speed)),
                  acceleration))
    return steering, acceleration


def integrate(position, heading, speed, steering, acceleration, crashed, impact, has_impact,
              dt: float):
    """`Vehicle.step` without the lane update (see `road.closest_lane`).

    Args:
        position: (..., 2) m; heading: (...) rad; speed: (...) m/s.
        steering: (...) rad; acceleration: (...) m/s^2: the controllers' commands.
        crashed: (...) bool; impact: (..., 2) m; has_impact: (...) bool.
        dt: integration step (s).

    Returns:
        (position, heading, speed, crashed) after one step; the impact is consumed.
    """
    steering, acceleration = clip_actions(steering, acceleration, speed, crashed)
    beta = jnp.arctan(1 / 2 * jnp.tan(steering))
    velocity = speed[..., None] * jnp.stack(
        [jnp.cos(heading + beta), jnp.sin(heading + beta)], axis=-1)
    position = position + velocity * dt
    position = jnp.where(has_impact[..., None], position + impact, position)
    crashed = crashed | has_impact
    heading = heading + speed * jnp.sin(beta) / (VEHICLE_LENGTH / 2) * dt
    speed = speed + acceleration * dt
    return position, heading, speed, crashed
