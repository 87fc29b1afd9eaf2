"""highway-env's collisions: `RoadObject.handle_collisions` and `utils.are_polygons_intersecting`.

`Road.step` checks, after moving every vehicle, the pairs (i, j > i) in list order and then
each vehicle against the obstacle. Each check is a separating-axis test of the two rectangles
over the 8 edge normals, with a "will intersect" variant that sweeps the first rectangle by the
relative displacement over dt; a will-intersect sets an impact (half each, or all of it for the
vehicle hitting the obstacle) applied at the next step, and an intersection crashes both.
A later pair overwrites an earlier pair's impact on the same vehicle, as in highway-env.

Written for one environment (batch with `jax.vmap`).
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from jaxmerge import scenario as sc
from jaxmerge.kinematics import VEHICLE_LENGTH, VEHICLE_WIDTH

OBSTACLE_LENGTH = 2.0  # m, `RoadObject.LENGTH`
OBSTACLE_WIDTH = 2.0  # m, `RoadObject.WIDTH`
NUM_OBJECTS = sc.NUM_VEHICLES + 1
OBSTACLE = sc.NUM_VEHICLES

# The checks in `Road.step`'s order: for each i, the vehicles after it, then the obstacle.
PAIRS = tuple((i, j) for i in range(sc.NUM_VEHICLES)
              for j in list(range(i + 1, sc.NUM_VEHICLES)) + [OBSTACLE])
PAIR_A = np.array([a for a, _ in PAIRS])
PAIR_B = np.array([b for _, b in PAIRS])
LENGTHS = np.array([VEHICLE_LENGTH] * sc.NUM_VEHICLES + [OBSTACLE_LENGTH])
WIDTHS = np.array([VEHICLE_WIDTH] * sc.NUM_VEHICLES + [OBSTACLE_WIDTH])
DIAGONALS = np.sqrt(LENGTHS**2 + WIDTHS**2)  # `RoadObject.diagonal`


def polygons(position, heading):
    """`RoadObject.polygon` without the closing point: (O, 4, 2) corners (m)."""
    half_l = LENGTHS[:, None] / 2
    half_w = WIDTHS[:, None] / 2
    px = np.concatenate([-half_l, -half_l, +half_l, +half_l], axis=1)  # (O, 4)
    py = np.concatenate([-half_w, +half_w, +half_w, -half_w], axis=1)
    c, s = jnp.cos(heading)[:, None], jnp.sin(heading)[:, None]
    x = (c * px + (-s) * py) + position[:, 0:1]
    y = (s * px + c * py) + position[:, 1:2]
    return jnp.stack([x, y], axis=-1)


def edge_normals(corners):
    """(O, 4, 2) unit normals of the edges p_k -> p_{k+1}: (p1y - p2y, p2x - p1x) / norm."""
    p1 = corners
    p2 = jnp.roll(corners, -1, axis=-2)
    normal = jnp.stack([-p2[..., 1] + p1[..., 1], p2[..., 0] - p1[..., 0]], axis=-1)
    return normal / jnp.sqrt(normal[..., 0] ** 2 + normal[..., 1] ** 2)[..., None]


def _interval_distance(min_a, max_a, min_b, max_b):
    return jnp.where(min_a < min_b, min_b - max_a, min_a - max_b)


def pair_tests(position, heading, speed, dt: float):
    """The collision test of every pair in `PAIRS`.

    Args:
        position: (O, 2) m; heading: (O,) rad; speed: (O,) m/s (the obstacle's are constant).
        dt: s, the sweep of the will-intersect test.

    Returns:
        (intersecting, will_intersect, translation): (P,), (P,), (P, 2) m.
    """
    corners = polygons(position, heading)
    normals = edge_normals(corners)
    velocity = speed[:, None] * jnp.stack([jnp.cos(heading), jnp.sin(heading)], axis=-1)
    a_corners, b_corners = corners[PAIR_A], corners[PAIR_B]  # (P, 4, 2)
    axes = jnp.concatenate([normals[PAIR_A], normals[PAIR_B]], axis=1)  # (P, 8, 2)

    def project(points):  # (P, 4, 2) on (P, 8, 2) -> (P, 8) min, max
        dots = (points[:, None, :, 0] * axes[:, :, None, 0]
                + points[:, None, :, 1] * axes[:, :, None, 1])
        return jnp.min(dots, axis=-1), jnp.max(dots, axis=-1)

    min_a, max_a = project(a_corners)
    min_b, max_b = project(b_corners)
    separated = _interval_distance(min_a, max_a, min_b, max_b) > 0
    displacement = velocity[PAIR_A] * dt - velocity[PAIR_B] * dt  # (P, 2)
    projection = axes[..., 0] * displacement[:, None, 0] + axes[..., 1] * displacement[:, None, 1]
    swept_min = jnp.where(projection < 0, min_a + projection, min_a)
    swept_max = jnp.where(projection < 0, max_a, max_a + projection)
    distance = _interval_distance(swept_min, swept_max, min_b, max_b)
    intersecting = ~jnp.any(separated, axis=-1)
    will_intersect = ~jnp.any(distance > 0, axis=-1)
    best = jnp.argmin(jnp.abs(distance), axis=-1)  # first minimum, as the strict '<' update
    best_axis = jnp.take_along_axis(axes, best[:, None, None], axis=1)[:, 0]
    best_distance = jnp.take_along_axis(jnp.abs(distance), best[:, None], axis=1)[:, 0]
    centre_difference = jnp.mean(a_corners, axis=1) - jnp.mean(b_corners, axis=1)
    toward = (centre_difference[:, 0] * best_axis[:, 0]
              + centre_difference[:, 1] * best_axis[:, 1]) > 0
    translation = best_distance[:, None] * jnp.where(toward[:, None], best_axis, -best_axis)

    # `_is_colliding`'s spherical pre-check, with the first object's speed only.
    gap = position[PAIR_B] - position[PAIR_A]
    near = ~(jnp.sqrt(gap[:, 0] ** 2 + gap[:, 1] ** 2)
             > (DIAGONALS[PAIR_A] + DIAGONALS[PAIR_B]) / 2 + speed[PAIR_A] * dt)
    return intersecting & near, will_intersect & near, translation


def resolve(crashed, impact, has_impact, intersecting, will_intersect, translation):
    """Apply the pair tests in `Road.step`'s order to the vehicles' crash and impact state.

    Args:
        crashed: (6,) bool; impact: (6, 2) m; has_impact: (6,) bool.
        intersecting, will_intersect: (P,) bool; translation: (P, 2) m.

    Returns:
        (crashed, impact, has_impact).
    """
    for p, (a, b) in enumerate(PAIRS):
        will = will_intersect[p]
        share = translation[p] if b == OBSTACLE else translation[p] / 2
        impact = impact.at[a].set(jnp.where(will, share, impact[a]))
        has_impact = has_impact.at[a].set(has_impact[a] | will)
        crashed = crashed.at[a].set(crashed[a] | intersecting[p])
        if b != OBSTACLE:
            impact = impact.at[b].set(jnp.where(will, -translation[p] / 2, impact[b]))
            has_impact = has_impact.at[b].set(has_impact[b] | will)
            crashed = crashed.at[b].set(crashed[b] | intersecting[p])
    return crashed, impact, has_impact
