"""highway-env's human drivers: IDM, MOBIL, neighbour search (vehicle/behavior.py, road/road.py).

The road's objects are the six vehicles plus the obstacle (slot 6), as `Road.vehicles +
Road.objects`, held as a tuple of seven `RoadObject`s whose fields are scalars. A neighbour
search runs highway-env's loop over the objects in list order, unrolled, for several egos at
once (arrays over the egos); the found object's fields are carried through the loop.

Why this shape: under `jax.vmap` an environment's scalar becomes a (batch,) array and its
(E,) array a (batch, E) one, and XLA's CPU backend compiles chains of elementwise operations
on those into vectorised loops. Masks over (egos, lanes, objects) with reductions over the
seven objects, the first version, cost 3x as much; stacking per-ego scalars computed apart
costs 5x (XLA evaluates a concatenation element by element, without vectorising).
See `fusion` for the other trap, recomputation.

Functions here are written for one environment (batch with `jax.vmap`).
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
DELTA = 4  # IDM's exponent (4.0 in highway-env), an integer power here
POLITENESS = 0.0  # MOBIL's politeness: 0, so the followers' terms of MOBIL's jerk vanish
LANE_CHANGE_MIN_ACC_GAIN = 0.2  # m/s^2
LANE_CHANGE_MAX_BRAKING_IMPOSED = 2.0  # m/s^2
LANE_CHANGE_DELAY = 1.0  # s
NEIGHBOUR_MARGIN = 1.0  # m, `on_lane(..., margin=1)` in `Road.neighbour_vehicles`

NUM_OBJECTS = sc.NUM_VEHICLES + 1
OBSTACLE_SLOT = sc.NUM_VEHICLES
OBSTACLE_LANE = sc.LANE_ID[("b", "c", 2)]  # the obstacle's `lane_index` (closest lane)

# Lane sets as bit masks (bit l = lane l): the lanes an object is on, and for each query lane
# the lanes `Road.neighbour_vehicles` searches (`road.SEARCH_LANES`); an object is a candidate
# when the two masks share a bit.
LANE_BITS = (1 << np.arange(road.NUM_LANES)).astype(np.int32)  # (9,)
SEARCH_BITS = np.array([int(np.sum(LANE_BITS[row])) for row in road.SEARCH_LANES],
                       np.int32)  # (9,)


@struct.dataclass
class RoadObject:
    """What the traffic models read of an object, or of several objects (fields of one shape).

    x (m); vx, vy (m/s), `Vehicle.velocity` = speed (cos h, sin h); dir_x, dir_y,
    `direction`; speed, target_speed (m/s); lane_x0 (m), x0 of the object's current lane;
    on_lanes: int32 bit mask of the lanes the object is on (`on_lane(margin=1)`).
    """

    x: jnp.ndarray
    vx: jnp.ndarray
    vy: jnp.ndarray
    dir_x: jnp.ndarray
    dir_y: jnp.ndarray
    speed: jnp.ndarray
    target_speed: jnp.ndarray
    lane_x0: jnp.ndarray
    on_lanes: jnp.ndarray

    def expand(self, axis: int) -> RoadObject:
        """Insert a broadcast axis into every field."""
        return jax.tree.map(lambda field: jnp.expand_dims(field, axis), self)


@struct.dataclass
class Neighbour:
    """The result of a neighbour search, per ego: the object found (its fields; zeros when
    there is none), whether there is one, and its slot (-1 when none)."""

    object: RoadObject
    exists: jnp.ndarray
    slot: jnp.ndarray
    obstacle_slot: int = struct.field(pytree_node=False, default=OBSTACLE_SLOT)

    @property
    def is_vehicle(self):
        """Whether the neighbour exists and is a vehicle (not the obstacle)."""
        return self.exists & (self.slot != self.obstacle_slot)


def _on_lane_bits(s, r):
    """(...,) int32 bit mask of the lanes where `on_lane(margin=1)` holds, from (..., 9)."""
    on = road.on_lane(s, r, NEIGHBOUR_MARGIN)
    return jnp.sum(jnp.where(on, LANE_BITS, 0), axis=-1).astype(jnp.int32)


def make_objects(position, cos, sin, speed, target_speed, lane) -> tuple[RoadObject, ...]:
    """The N + 1 objects, in list order, from the vehicles' (N,) fields and the obstacle last
    (N = 6 on the paper's road); every field a scalar. cos, sin: (N,) of the headings,
    computed once by the caller (`dynamics.heading_trigonometry`; see `fusion`: otherwise XLA
    evaluates the trigonometry in every consumer of every field)."""
    dtype = position.dtype
    s, r = road.local_coordinates(position)  # (6, 9)
    on_lanes = _on_lane_bits(s, r)
    lane_x0 = jnp.asarray(road.LANE_X0, dtype)[lane]
    vehicles = tuple(
        RoadObject(x=position[k, 0], vx=speed[k] * cos[k], vy=speed[k] * sin[k],
                   dir_x=cos[k], dir_y=sin[k], speed=speed[k], target_speed=target_speed[k],
                   lane_x0=lane_x0[k], on_lanes=on_lanes[k])
        for k in range(position.shape[0]))
    obstacle_position = jnp.asarray(sc.OBSTACLE_POSITION, dtype)
    zero = jnp.zeros((), dtype)
    obstacle = RoadObject(
        x=obstacle_position[0], vx=zero, vy=zero, dir_x=jnp.ones((), dtype), dir_y=zero,
        speed=zero, target_speed=zero, lane_x0=jnp.asarray(road.LANE_X0[OBSTACLE_LANE], dtype),
        on_lanes=_on_lane_bits(*road.local_coordinates(obstacle_position)))
    return vehicles + (obstacle,)


def select(objects: tuple[RoadObject, ...], slots) -> RoadObject:
    """The objects at static slots (E,), as one RoadObject with fields (E,)."""
    return jax.tree.map(lambda *fields: jnp.stack(fields),
                        *[objects[slot] for slot in slots])


def neighbours(objects: tuple[RoadObject, ...], ego_slots, query_lane):
    """`Road.neighbour_vehicles(vehicle, lane)` with connected lanes, for E egos at once.

    Args:
        objects: the road's objects, from `make_objects` (the obstacle last).
        ego_slots: (E,) the egos' static slots.
        query_lane: (E,) int lane ids to search, per ego.

    Returns:
        (front, rear) `Neighbour`s, fields (E,). Candidates are the other objects on any lane
        highway-env searches for the query lane (`road.SEARCH_LANES`); s = x - x0(query lane)
        for all of them (see `road`). As highway-env's loop in list order: front, the
        smallest s >= the ego's, replaced on s_v <= s_front (the last on ties); rear, the
        largest s < the ego's, replaced on s_v > s_rear (the first on ties).
    """
    ego_slots = np.asarray(ego_slots)
    dtype = objects[0].x.dtype
    searched = jnp.asarray(SEARCH_BITS)[query_lane]  # (E,)
    x0 = jnp.asarray(road.LANE_X0, dtype)[query_lane]  # (E,)
    s_ego = select(objects, ego_slots).x - x0
    nothing = jax.tree.map(lambda field: jnp.zeros(ego_slots.shape, field.dtype), objects[0])
    none = jnp.full(ego_slots.shape, -1)
    front = [jnp.full(ego_slots.shape, jnp.inf, dtype), nothing, none]  # s, object, slot
    rear = [jnp.full(ego_slots.shape, -jnp.inf, dtype), nothing, none]
    for slot, other in enumerate(objects):
        candidate = ((searched & other.on_lanes) != 0) & (ego_slots != slot)
        s_other = other.x - x0
        for found, replace in (
                (front, candidate & (s_ego <= s_other) & (s_other <= front[0])),
                (rear, candidate & (s_other < s_ego) & (s_other > rear[0]))):
            found[:] = [jnp.where(replace, s_other, found[0]),
                        jax.tree.map(lambda new, old, r=replace: jnp.where(r, new, old), other,
                                     found[1]),
                        jnp.where(replace, slot, found[2])]
    return tuple(Neighbour(object=obj, exists=slot >= 0, slot=slot,
                           obstacle_slot=len(objects) - 1)
                 for _, obj, slot in (front, rear))


def desired_gap(ego: RoadObject, front: RoadObject):
    """`IDMVehicle.desired_gap` (projected): d0 + v tau + v dv / (2 sqrt(a b)), m."""
    ab = -COMFORT_ACC_MAX * COMFORT_ACC_MIN
    dv = (ego.vx - front.vx) * ego.dir_x + (ego.vy - front.vy) * ego.dir_y
    return DISTANCE_WANTED + ego.speed * TIME_WANTED + ego.speed * dv / (2 * np.sqrt(ab))


def idm_acceleration(ego: RoadObject, ego_is_vehicle, front: RoadObject, has_front):
    """`IDMVehicle.acceleration(ego, front)`, m/s^2; 0 when there is no ego or it is the obstacle.

    The ego's desired speed is clipped to its lane's speed limit (30 m/s on every lane); the
    gap is along the ego's lane, (x_front - x0) - (x_ego - x0), as `lane_distance_to`. DELTA = 4
    and the square are integer powers (multiplications): XLA's `pow` with a float exponent
    goes through exp and log, several times the cost, for a result that differs from numpy's
    `power` by rounding only (~1e-16 relative in float64).
    """
    target = jnp.clip(ego.target_speed, 0, sc.SPEED_LIMIT)
    free = COMFORT_ACC_MAX * (
        1 - jax.lax.integer_pow(jnp.maximum(ego.speed, 0) / jnp.abs(road.not_zero(target)),
                                DELTA))
    distance = (front.x - ego.lane_x0) - (ego.x - ego.lane_x0)
    interaction = COMFORT_ACC_MAX * jax.lax.integer_pow(
        desired_gap(ego, front) / road.not_zero(distance), 2)
    acceleration = jnp.where(has_front, free - interaction, free)
    return jnp.where(ego_is_vehicle, acceleration, 0.0)


def mobil_choice(objects: tuple[RoadObject, ...], ego_slots, lane, target_lane, s, r,
                 current_acceleration):
    """`IDMVehicle.change_lane_policy`'s MOBIL branch: the target lanes after a decision.

    For each side lane of the current lane, left then right (a later acceptance overrides an
    earlier one): the lane is reachable, the ego moves (|v| >= 1 m/s), the new follower's
    predicted acceleration is >= -2 m/s^2, and the ego gains at least 0.2 m/s^2. Politeness
    is 0, so the followers' gains drop out of the jerk. The caller decides when this runs
    (timer past LANE_CHANGE_DELAY, on the target lane, not crashed).

    Args:
        objects: as `neighbours`; ego_slots: (E,) the deciding humans' static slots.
        lane, target_lane: (E,) int; s, r: (E, 9) the egos' local coordinates on every lane.
        current_acceleration: (E,) m/s^2, the egos' IDM accelerations behind their current
            front vehicles (MOBIL's `self_a`).

    Returns:
        (E,) int the target lanes after the decision.
    """
    me = select(objects, ego_slots)
    reachable = road.reachable(s, r)  # (E, 9)
    choice = target_lane
    for side in (0, 1):  # left, right
        side_lane = jnp.asarray(road.SIDE_LANES[:, side])[lane]
        exists = side_lane >= 0
        side_lane = jnp.maximum(side_lane, 0)
        front_new, rear_new = neighbours(objects, ego_slots, side_lane)
        new_following_pred_a = idm_acceleration(rear_new.object, rear_new.is_vehicle, me, True)
        self_pred_a = idm_acceleration(me, True, front_new.object, front_new.exists)
        reach = jnp.take_along_axis(reachable, side_lane[:, None], axis=-1)[:, 0]
        accept = (exists & reach & ~(jnp.abs(me.speed) < 1)
                  & ~(new_following_pred_a < -LANE_CHANGE_MAX_BRAKING_IMPOSED)
                  & ~(self_pred_a - current_acceleration < LANE_CHANGE_MIN_ACC_GAIN))
        choice = jnp.where(accept, side_lane, choice)
    return choice


def aborts_for(me: RoadObject, other: RoadObject):
    """The pairwise part of MOBIL's abort rule, bool (broadcast of the fields' shapes): `other`
    is ahead of `me` along me's lane by 0 < d < desired_gap(me, other).

    `change_lane_policy` aborts an ongoing change when such another vehicle, not on the target
    lane but heading to it, exists; the target comparisons depend on the order of decisions
    and are made by the caller.
    """
    d = (other.x - me.lane_x0) - (me.x - me.lane_x0)
    return (0 < d) & (d < desired_gap(me, other))
