"""The receivers' observations, one module for both simulators.

Two kinds, chosen by `Layout.observation` (`OBSERVATIONS`):

- "paper" (`observe`): the paper's state for its one receiver: x, y, vx, vy of every vehicle in
  `road.vehicles` slot order, then each sender's intent vector z (zeros when not shared).
  Decision (docs/scenario.md): fixed slots, absolute coordinates scaled to order one (so AV 1's
  place along the road, and hence the merge zone, is visible; highway-env's `Kinematics` would
  clip x at 200 m). The reference computes it with this same function.
- "kinematics" (`kinematic_rows`): highway-env's `KinematicObservation` (`OBSERVATION_CONFIG`)
  per receiver, with the senders' intents as extra columns. The reference uses highway-env's
  own `KinematicObservation` with this config.

Both functions take the array module (`numpy` or `jax.numpy`) as their first argument; this
module imports no JAX, so the reference needs none.
"""

from __future__ import annotations

import numpy as np

from jaxmerge import scenario as sc

OBSERVATIONS = ("kinematics", "paper")

PERCEPTION_DISTANCE = 5.0 * 40.0  # m, `AbstractEnv.PERCEPTION_DISTANCE` (5 Vehicle.MAX_SPEED)
KINEMATICS_FEATURES = ("presence", "x", "y", "vx", "vy")  # `KinematicObservation.FEATURES`
# Normalisation ranges (decision): highway-env's defaults for x, vx, vy (5 and 2 MAX_SPEED);
# y over the widest road here (3 lanes, 12 m), given explicitly because highway-env's default
# is computed once, from the receiver's lane at the first observation, and then cached. No
# clipping (decision): the receiver's own absolute x (up to 460 m / 200 m = 2.3) stays
# visible, where highway-env's clip at 1 would hide where the merge zone is (200 m).
FEATURES_RANGE = {"x": (-200.0, 200.0), "y": (-12.0, 12.0), "vx": (-80.0, 80.0),
                  "vy": (-80.0, 80.0)}
INTENT_COLUMNS = len(sc.INTENT_VECTOR_ORDER)
OBS_FEATURES = len(KINEMATICS_FEATURES) + INTENT_COLUMNS
SEE_BEHIND_LIMIT = -2 * 5.0  # m, `close_objects_to`: obstacles count only from -2 LENGTH ahead
# The highway-env configuration of the same observation (the reference's).
OBSERVATION_CONFIG = {
    "type": "Kinematics", "features": list(KINEMATICS_FEATURES),
    "features_range": {k: list(v) for k, v in FEATURES_RANGE.items()},
    "absolute": False, "normalize": True, "clip": False, "see_behind": True,
    "order": "sorted", "include_obstacles": True,
}
_LANE_X0 = np.array([lane.x0 for lane in sc.LANES])  # (9,) m


def paper_dim(num_vehicles: int, num_senders: int) -> int:
    """Length of the "paper" observation: 4 per vehicle, 5 per sender (29 on the paper's)."""
    return num_vehicles * sc.OBS_FEATURES_PER_VEHICLE + num_senders * INTENT_COLUMNS


def observe(xp, position, heading, speed, observed_intent):
    """The paper's observation vector.

    Args:
        xp: `numpy` or `jax.numpy`.
        position: (..., N, 2) world positions (m).
        heading: (..., N) headings (rad).
        speed: (..., N) speeds (m/s).
        observed_intent: (..., 5 M) z: the senders' intent vectors, or zeros when not shared.

    Returns:
        (..., 4 N + 5 M) float32: per vehicle [x / 100 m, y / 10 m, vx / 30 m/s, vy / 30 m/s],
        then z. Velocity is highway-env's `Vehicle.velocity`: speed * (cos, sin) heading.
    """
    vx = speed * xp.cos(heading)
    vy = speed * xp.sin(heading)
    per_vehicle = xp.stack(
        [position[..., 0] / sc.OBS_X_SCALE, position[..., 1] / sc.OBS_Y_SCALE,
         vx / sc.OBS_V_SCALE, vy / sc.OBS_V_SCALE],
        axis=-1,
    )
    flat = per_vehicle.reshape(per_vehicle.shape[:-2] + (-1,))
    return xp.concatenate([flat, observed_intent], axis=-1).astype(xp.float32)


def _lmap(value, lo: float, hi: float):
    """`utils.lmap(v, [lo, hi], [-1, 1])`: -1 + (v - lo) * 2 / (hi - lo), in that order."""
    return -1.0 + (value - lo) * (1.0 - -1.0) / (hi - lo)


def kinematic_rows(xp, position, heading, speed, lane, ego_slots, observed: int,
                   intent_rows=None):
    """highway-env's `KinematicObservation.observe` (`OBSERVATION_CONFIG`) for several egos.

    Args:
        xp: `numpy` or `jax.numpy`.
        position: (N, 2) m; heading: (N,) rad; speed: (N,) m/s; lane: (N,) int lane ids.
        ego_slots: static (E,) the observers' slots.
        observed: rows per observation (the ego included).
        intent_rows: (N + 1, C) extra columns per object (the obstacle last), or None.

    Returns:
        (E, observed, 5 + C) float32.

    `Road.close_objects_to(ego, 200 m, observed - 1, see_behind=True, sort=True)`: the other
    vehicles within 200 m, the obstacle within 200 m and less than 10 m behind along the ego's
    lane, sorted (stably, vehicles then the obstacle) by |`lane_distance_to`|.
    """
    dtype = position.dtype
    n = position.shape[0]
    ego_slots = np.asarray(ego_slots)
    cos, sin = xp.cos(heading), xp.sin(heading)
    vx, vy = speed * cos, speed * sin
    obstacle = xp.asarray(sc.OBSTACLE_POSITION, dtype)
    x = xp.concatenate([position[:, 0], obstacle[:1]])  # (N + 1,)
    y = xp.concatenate([position[:, 1], obstacle[1:]])
    zero = xp.zeros((1,), dtype)
    ovx, ovy = xp.concatenate([vx, zero]), xp.concatenate([vy, zero])
    presence = xp.ones((n + 1,), dtype)

    ex, ey = x[ego_slots, None], y[ego_slots, None]  # (E, 1)
    x0 = xp.asarray(_LANE_X0, dtype)[lane[ego_slots]][:, None]
    along = (x[None] - x0) - (ex - x0)  # (E, N + 1) `lane_distance_to`
    dx, dy = x[None] - ex, y[None] - ey
    within = xp.sqrt(dx * dx + dy * dy) < PERCEPTION_DISTANCE
    is_ego = np.arange(n + 1)[None] == ego_slots[:, None]
    is_obstacle = np.arange(n + 1)[None] == n
    keep = within & ~is_ego & (~is_obstacle | (SEE_BEHIND_LIMIT < along))
    key = xp.where(keep, xp.abs(along), xp.inf)
    order = xp.argsort(key, axis=-1, stable=True)[:, :observed - 1]  # (E, V - 1)
    present = xp.take_along_axis(keep, order, axis=-1)

    columns = [xp.where(present, 1.0, 0.0)]
    ego_columns = [presence[ego_slots]]
    for name, values in (("x", x), ("y", y), ("vx", ovx), ("vy", ovy)):
        lo, hi = FEATURES_RANGE[name]
        relative = values[order] - values[ego_slots][:, None]
        columns.append(xp.where(present, _lmap(relative, lo, hi), 0.0))
        ego_columns.append(_lmap(values[ego_slots], lo, hi))
    ego_row = xp.stack(ego_columns, axis=-1)[:, None]  # (E, 1, 5)
    other_rows = xp.stack(columns, axis=-1)  # (E, V - 1, 5)
    obs = xp.concatenate([ego_row, other_rows], axis=1)
    if intent_rows is not None:
        extra = xp.concatenate(
            [intent_rows[ego_slots][:, None],
             xp.where(present[..., None], intent_rows[order], 0.0)], axis=1)
        obs = xp.concatenate([obs, extra], axis=-1)
    return obs.astype(xp.float32)
