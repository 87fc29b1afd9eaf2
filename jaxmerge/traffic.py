"""highway-env's human drivers: IDM, MOBIL, neighbour search (vehicle/behavior.py, road/road.py).

The road's objects are the six vehicles plus the obstacle (slot 6), as `Road.vehicles +
Road.objects`. Everything is dense over objects: a neighbour is a one-hot mask over the seven
objects rather than a gather, which XLA's CPU backend fuses well (PERFORMANCE.md).

Functions here are written for one environment (batch with `jax.vmap`). Shapes: O = 7
objects, L = 9 lanes, E = ego vehicles asked about, Q = query lanes per ego.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from jaxmerge import road
from jaxmerge import scenario as sc

# IDMVehicle's constants.
ACC_MAX = 6.0  # m/s^2
COMFORT_ACC_MAX = 3.0  # m/s^2
COMFORT_ACC_MIN = -5.0  # m/s^2
DISTANCE_WANTED = 5.0 + 5.0  # m, 5 + ControlledVehicle.LENGTH
TIME_WANTED = 1.5  # s
DELTA = 4.0
POLITENESS = 0.0  # MOBIL's politeness: 0, so the followers' terms of MOBIL's jerk vanish
LANE_CHANGE_MIN_ACC_GAIN = 0.2  # m/s^2
LANE_CHANGE_MAX_BRAKING_IMPOSED = 2.0  # m/s^2
LANE_CHANGE_DELAY = 1.0  # s
NEIGHBOUR_MARGIN = 1.0  # m, `on_lane(..., margin=1)` in `Road.neighbour_vehicles`

NUM_OBJECTS = sc.NUM_VEHICLES + 1
OBSTACLE_SLOT = sc.NUM_VEHICLES
OBSTACLE_LANE = sc.LANE_ID[("b", "c", 2)]  # the obstacle's `lane_index` (closest lane)


@struct.dataclass
class Objects:
    """What the traffic models read of an object (or of a selection of objects).

    Every field is a scalar per object, of shape S: S = (O,) for the road's objects, any shape
    for a selection (no trailing vector axes: XLA's CPU backend fuses scalar fields into
    vectorised loops, where (..., 2) vectors cost several times more). x (m); vx, vy (m/s),
    `Vehicle.velocity` = speed (cos h, sin h); dir_x, dir_y, `direction`; speed, target_speed
    (m/s); lane_x0 (m), x0 of the object's current lane; is_vehicle (False for the obstacle,
    which IDM treats as no ego at all, and which stands still).
    """

    x: jnp.ndarray
    vx: jnp.ndarray
    vy: jnp.ndarray
    dir_x: jnp.ndarray
    dir_y: jnp.ndarray
    speed: jnp.ndarray
    target_speed: jnp.ndarray
    lane_x0: jnp.ndarray
    is_vehicle: jnp.ndarray

    _FLOAT_FIELDS = ("x", "vx", "vy", "dir_x", "dir_y", "speed", "target_speed", "lane_x0")

    def pick(self, one_hot) -> Objects:
        """Select with one-hot masks (..., O) -> fields (...); zeros where the mask is empty.

        A masked sum, exact for finite values (x + 0 = x), instead of a gather.
        """
        fields = {name: jnp.sum(jnp.where(one_hot, getattr(self, name), 0.0), axis=-1)
                  for name in self._FLOAT_FIELDS}
        return Objects(**fields, is_vehicle=jnp.any(one_hot & self.is_vehicle, axis=-1))

    def slots(self, ids) -> Objects:
        """The objects at static slot ids (E,) -> fields (E,)."""
        ids = np.asarray(ids)
        return jax.tree.map(lambda field: field[ids], self)

    def expand(self, axis: int = -1) -> Objects:
        """Insert a broadcast axis into every field."""
        return jax.tree.map(lambda field: jnp.expand_dims(field, axis), self)


def make_objects(position, heading, speed, target_speed, lane) -> Objects:
    """The seven objects from the vehicles' (6,) fields and the static obstacle."""
    dtype = position.dtype
    cos, sin = jnp.cos(heading), jnp.sin(heading)

    def append(values, obstacle_value):
        return jnp.concatenate([values, jnp.asarray(obstacle_value, dtype)[None]], axis=0)

    return Objects(
        x=append(position[:, 0], sc.OBSTACLE_POSITION[0]),
        vx=append(speed * cos, 0.0), vy=append(speed * sin, 0.0),
        dir_x=append(cos, 1.0), dir_y=append(sin, 0.0),
        speed=append(speed, 0.0),
        target_speed=append(target_speed, 0.0),
        lane_x0=append(jnp.asarray(road.LANE_X0, dtype)[lane], road.LANE_X0[OBSTACLE_LANE]),
        is_vehicle=jnp.arange(NUM_OBJECTS) < sc.NUM_VEHICLES,
    )


def objects_on_lanes(vehicle_s, vehicle_r):
    """(O, L) bool: each object is on each lane with `on_lane(margin=1)`.

    Args:
        vehicle_s, vehicle_r: (6, L) the vehicles' local coordinates on every lane.
    """
    obstacle_s, obstacle_r = road.local_coordinates(jnp.asarray(sc.OBSTACLE_POSITION,
                                                                vehicle_s.dtype))
    s = jnp.concatenate([vehicle_s, obstacle_s[None]], axis=0)
    r = jnp.concatenate([vehicle_r, obstacle_r[None]], axis=0)
    return road.on_lane(s, r, NEIGHBOUR_MARGIN)


def neighbours(objects: Objects, on_lanes, ego_ids, query_lane):
    """`Road.neighbour_vehicles(vehicle, lane)` with connected lanes.

    Args:
        objects: the road's objects, fields (O,).
        on_lanes: (O, L) from `objects_on_lanes`.
        ego_ids: (E,) static slots of the ego vehicles.
        query_lane: (E, Q) int lane ids to search, per ego.

    Returns:
        (front, rear): (E, Q, O) one-hot masks, all False when there is none. Candidates are
        the other objects on any lane highway-env searches for the query lane
        (`road.SEARCH_LANES`); s = x - x0(query lane) for all of them (see `road`). Front: the
        smallest s >= the ego's, the last in list order on ties (highway-env replaces on
        s_v <= s_front); rear: the largest s < the ego's, the first on ties.
    """
    ego_ids = np.asarray(ego_ids)
    searched = jnp.asarray(road.SEARCH_LANES)[query_lane]  # (E, Q, L)
    candidate = jnp.any(searched[:, :, None, :] & on_lanes[None, None], axis=-1)  # (E, Q, O)
    not_self = np.arange(NUM_OBJECTS)[None, :] != ego_ids[:, None]  # (E, O)
    candidate = candidate & not_self[:, None, :]
    x0 = jnp.asarray(road.LANE_X0, objects.x.dtype)[query_lane]  # (E, Q)
    s_ego = objects.x[ego_ids][:, None] - x0  # (E, Q)
    s_obj = objects.x[None, None, :] - x0[..., None]  # (E, Q, O)
    is_front = candidate & (s_ego[..., None] <= s_obj)
    is_rear = candidate & (s_obj < s_ego[..., None])
    front_index = NUM_OBJECTS - 1 - jnp.argmin(
        jnp.where(is_front, s_obj, jnp.inf)[..., ::-1], axis=-1)
    rear_index = jnp.argmax(jnp.where(is_rear, s_obj, -jnp.inf), axis=-1)
    ids = jnp.arange(NUM_OBJECTS)
    front = (ids == front_index[..., None]) & jnp.any(is_front, axis=-1, keepdims=True)
    rear = (ids == rear_index[..., None]) & jnp.any(is_rear, axis=-1, keepdims=True)
    return front, rear


def desired_gap(ego: Objects, front: Objects):
    """`IDMVehicle.desired_gap` (projected): d0 + v tau + v dv / (2 sqrt(a b)), m."""
    ab = -COMFORT_ACC_MAX * COMFORT_ACC_MIN
    dv = (ego.vx - front.vx) * ego.dir_x + (ego.vy - front.vy) * ego.dir_y
    return DISTANCE_WANTED + ego.speed * TIME_WANTED + ego.speed * dv / (2 * np.sqrt(ab))


def idm_acceleration(ego: Objects, ego_exists, front: Objects, has_front):
    """`IDMVehicle.acceleration(ego, front)`, m/s^2; 0 when there is no ego or it is the obstacle.

    The ego's desired speed is clipped to its lane's speed limit (30 m/s on every lane); the
    gap is along the ego's lane, (x_front - x0) - (x_ego - x0), as `lane_distance_to`.
    """
    target = jnp.clip(ego.target_speed, 0, sc.SPEED_LIMIT)
    free = COMFORT_ACC_MAX * (
        1 - jnp.power(jnp.maximum(ego.speed, 0) / jnp.abs(road.not_zero(target)), DELTA))
    distance = (front.x - ego.lane_x0) - (ego.x - ego.lane_x0)
    interaction = COMFORT_ACC_MAX * jnp.power(desired_gap(ego, front) / road.not_zero(distance),
                                              2)
    acceleration = jnp.where(has_front, free - interaction, free)
    return jnp.where(ego_exists & ego.is_vehicle, acceleration, 0.0)


def mobil_choice(objects: Objects, on_lanes, ego_ids, lane, target_lane, s, r, front_current):
    """`IDMVehicle.change_lane_policy`'s MOBIL branch: the target lane after a decision.

    For each side lane of the current lane, left then right (a later acceptance overrides an
    earlier one): the lane is reachable, the ego moves (|v| >= 1 m/s), the new follower's
    predicted acceleration is >= -2 m/s^2, and the ego gains at least 0.2 m/s^2. Politeness
    is 0, so the followers' gains drop out of the jerk. The caller decides when this runs
    (timer past LANE_CHANGE_DELAY, on the target lane, not crashed).

    Args:
        objects, on_lanes: as `neighbours`; ego_ids: (E,) static slots.
        lane, target_lane: (E,) int; s, r: (E, L) the egos' local coordinates on every lane.
        front_current: (E, O) one-hot front object on the ego's current lane.

    Returns:
        (E,) int the target lane after the decision.
    """
    sides = jnp.asarray(road.SIDE_LANES)[lane]  # (E, 2)
    side_exists = sides >= 0
    side = jnp.maximum(sides, 0)
    front_new, rear_new = neighbours(objects, on_lanes, ego_ids, side)  # (E, 2, O)
    me = objects.slots(ego_ids)
    me_per_side = me.expand(-1)  # fields (E, 1)
    new_following_pred_a = idm_acceleration(objects.pick(rear_new), jnp.any(rear_new, -1),
                                            me_per_side, True)
    self_pred_a = idm_acceleration(me_per_side, True, objects.pick(front_new),
                                   jnp.any(front_new, -1))
    self_a = idm_acceleration(me, True, objects.pick(front_current), jnp.any(front_current, -1))
    reach = jnp.take_along_axis(road.reachable(s, r), side, axis=-1)
    moving = ~(jnp.abs(me.speed) < 1)
    accept = (side_exists & reach & moving[:, None]
              & ~(new_following_pred_a < -LANE_CHANGE_MAX_BRAKING_IMPOSED)
              & ~(self_pred_a - self_a[:, None] < LANE_CHANGE_MIN_ACC_GAIN))
    choice = jnp.where(accept[:, 0], side[:, 0], target_lane)
    return jnp.where(accept[:, 1], side[:, 1], choice)


def abort_conditions(objects: Objects):
    """The pairwise part of MOBIL's abort rule: (6, 6) bool, [deciding i, other v].

    `change_lane_policy` aborts i's ongoing change when some other vehicle v, not on i's
    target lane but heading to it, is ahead of i by 0 < d < desired_gap(i, v). This returns
    v != i and 0 < d < d*; the target comparisons depend on the order of decisions and are
    made by the caller.
    """
    ids = np.arange(sc.NUM_VEHICLES)
    vehicles = objects.slots(ids)
    me = vehicles.expand(-1)  # (6, 1)
    other = vehicles.expand(0)  # (1, 6)
    d = (other.x - me.lane_x0) - (me.x - me.lane_x0)
    d_star = desired_gap(me, other)
    return (ids[:, None] != ids[None, :]) & (0 < d) & (d < d_star)
