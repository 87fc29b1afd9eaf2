"""AV 1's observation, one function for both simulators.

The paper's state: x, y, vx, vy of AV 1, AV 2 and each human, plus the auxiliary intent state z
(the intent vector when sharing is on, zeros when off). Decision (docs/scenario.md): fixed slots in
`road.vehicles` order, absolute coordinates scaled to order one (so AV 1's place along the road,
and hence the merge zone, is visible; highway-env's `Kinematics` would clip x at 200 m).

`observe` takes the array module (`numpy` or `jax.numpy`) as its first argument, so the
highway-env reference and the JAX simulator compute the observation with the same code.
"""

from __future__ import annotations

from jaxmerge.scenario import OBS_V_SCALE, OBS_X_SCALE, OBS_Y_SCALE


def observe(xp, position, heading, speed, observed_intent):
    """The observation vector.

    Args:
        xp: `numpy` or `jax.numpy`.
        position: (..., 6, 2) world positions (m).
        heading: (..., 6) headings (rad).
        speed: (..., 6) speeds (m/s).
        observed_intent: (..., 5) z^{1<-2}: the intent vector, or zeros when not shared.

    Returns:
        (..., 29) float32: per vehicle [x / 100 m, y / 10 m, vx / 30 m/s, vy / 30 m/s], then z.
        Velocity is highway-env's `Vehicle.velocity`: speed * (cos heading, sin heading).
    """
    vx = speed * xp.cos(heading)
    vy = speed * xp.sin(heading)
    per_vehicle = xp.stack(
        [position[..., 0] / OBS_X_SCALE, position[..., 1] / OBS_Y_SCALE,
         vx / OBS_V_SCALE, vy / OBS_V_SCALE],
        axis=-1,
    )
    flat = per_vehicle.reshape(per_vehicle.shape[:-2] + (-1,))
    return xp.concatenate([flat, observed_intent], axis=-1).astype(xp.float32)
