"""One integration sub-step of the whole road, and one policy step of sub-steps.

Mirrors highway-env's `AbstractEnv._simulate`: on the first sub-step of a policy step the
meta-actions of AV 1 (the agent) and AV 2 (the sender) are applied (`action_type.act`), then
every sub-step `Road.act` runs each vehicle's decision in list order, `Road.step` moves all
vehicles and then checks collisions in pair order.

Decisions are sequential in highway-env only through MOBIL's abort rule, which reads the other
vehicles' `target_lane_index`: a human deciding later sees the targets that earlier vehicles
set in the same pass. The targets are therefore updated slot by slot (a static loop over the
humans, reading only the earlier humans' new targets); everything that does not depend on the
order is computed for all vehicles at once.

The vehicle count is static: a `Fleet` says how many meta-action (`MDPVehicle`) slots lead
the list, each with its target speeds, and how many humans follow them. Every function takes
it as a static argument, the paper's six vehicles (`PAPER_FLEET`) by default; the loops over
vehicles unroll over its counts (`jaxmerge.env` runs other layouts through them).

Written for one environment (batch with `jax.vmap`).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from jaxmerge import collision, control, kinematics, road, traffic
from jaxmerge import scenario as sc
from jaxmerge.fusion import materialize
from jaxmerge.state import VehicleState

DT = 1.0 / sc.SIMULATION_FREQUENCY  # s
HUMANS = np.arange(2, sc.NUM_VEHICLES)  # IDMVehicle slots
AVS = np.array([0, 1])  # MDPVehicle slots: AV 1, AV 2
IS_HUMAN = np.isin(np.arange(sc.NUM_VEHICLES), HUMANS)
TARGET_SPEEDS = (sc.AV1_TARGET_SPEEDS, sc.AV2_TARGET_SPEEDS)


@dataclasses.dataclass(frozen=True)
class Fleet:
    """The road's vehicles by kind, in `road.vehicles` order (static, hashable).

    Attributes:
        target_speeds: per meta-action vehicle (slots 0..C-1, `MDPVehicle`), its target speeds
            (m/s).
        num_humans: the `IDMVehicle`s, slots C..N-1.
    """

    target_speeds: tuple[tuple[float, ...], ...]
    num_humans: int

    @property
    def num_controlled(self) -> int:
        return len(self.target_speeds)

    @property
    def num_vehicles(self) -> int:
        return self.num_controlled + self.num_humans

    @property
    def humans(self) -> np.ndarray:
        return np.arange(self.num_controlled, self.num_vehicles)

    @property
    def controlled(self) -> np.ndarray:
        return np.arange(self.num_controlled)

    @property
    def is_human(self) -> np.ndarray:
        return np.arange(self.num_vehicles) >= self.num_controlled


PAPER_FLEET = Fleet(TARGET_SPEEDS, sc.NUM_HUMANS)  # AV 1, AV 2, four humans


def apply_meta_actions(vehicles: VehicleState, actions,
                       fleet: Fleet = PAPER_FLEET) -> VehicleState:
    """`action_type.act` for every meta-action vehicle: (C,) int actions (IDLE = none); on the
    paper's road AV 1's and the sender's act for AV 2.

    `ControlledVehicle.act(action)` runs `follow_road` first, then changes the targets.
    """
    c = fleet.num_controlled
    s, r = road.local_coordinates(vehicles.position[:c])
    target_lane = control.follow_road(vehicles.target_lane[:c], s)
    lanes, speeds = [], []
    for slot in range(c):
        lane, speed = control.apply_meta_action(
            actions[slot], target_lane[slot], vehicles.target_speed[slot], vehicles.speed[slot],
            s[slot], r[slot], fleet.target_speeds[slot])
        lanes.append(lane)
        speeds.append(speed)
    return vehicles.replace(
        target_lane=vehicles.target_lane.at[:c].set(jnp.stack(lanes)),
        target_speed=vehicles.target_speed.at[:c].set(jnp.stack(speeds)))


def decide(vehicles: VehicleState, cos_heading, sin_heading, fleet: Fleet = PAPER_FLEET):
    """`Road.act`: every vehicle's targets and (steering, acceleration) commands.

    Args:
        vehicles: the road's vehicles; cos_heading, sin_heading: (N,) of their headings.
        fleet: the vehicles' kinds (static).

    Returns:
        (vehicles with updated target_lane and timer, tan(steering) (N,),
        acceleration (N,) m/s^2).
    """
    v = vehicles
    n, is_human, avs = fleet.num_vehicles, fleet.is_human, fleet.controlled
    s, r = road.local_coordinates(v.position)  # (6, L)
    objects = traffic.make_objects(v.position, cos_heading, sin_heading, v.speed,
                                   v.target_speed, v.lane)

    # A crashed IDM vehicle returns from `act` before anything; MDP vehicles always act.
    acts = ~(v.crashed & is_human)
    followed = jnp.where(acts, control.follow_road(v.target_lane, s), v.target_lane)
    on_target = v.lane == followed
    # MOBIL runs for humans on their target lane whose timer fires (`do_every`: delay < timer).
    fires = acts & is_human & on_target & (traffic.LANE_CHANGE_DELAY < v.timer)
    timer = jnp.where(fires, 0.0, v.timer)
    same_road = jnp.asarray(road.LANE_ROAD)[v.lane] == jnp.asarray(road.LANE_ROAD)[followed]

    # What each human's decision reads that does not depend on the order of decisions: its
    # IDM acceleration on its current lane, MOBIL's choice, and the pairwise abort conditions,
    # each for the humans at once and computed once (`fusion`): otherwise XLA evaluates
    # them again in every reader of the decisions below, and in a loop it cannot vectorise.
    h = fleet.humans
    me = traffic.select(objects, h)  # fields (H,)
    front, _ = traffic.neighbours(objects, h, v.lane[h])
    idm_current = materialize(traffic.idm_acceleration(me, True, front.object, front.exists))
    mobil_target = materialize(
        traffic.mobil_choice(objects, h, v.lane[h], followed[h], s[h], r[h], idm_current))
    everyone = traffic.select(objects, np.arange(n))
    close_ahead = traffic.aborts_for(me.expand(-1), everyone.expand(0))  # (H, N)
    close_ahead = materialize(close_ahead.astype(s.dtype)) > 0

    # Decisions in list order: the AVs' targets are the followed ones; the humans' abort rule
    # reads the targets of slots < i as already decided in this pass and of slots > i as they
    # were before it. Human i aborts a change to its followed lane when a close vehicle ahead,
    # not on that lane, heads to it. Only the targets of the humans before i depend on the
    # order: what the rule reads of the AVs and of the humans after i is known before the
    # pass and is tested for all humans at once, so that the unrolled loop runs over the
    # pairs of humans only: at 16 vehicles this function compiled to 4,113 instructions with
    # the loop over humans x vehicles, 1,122 with it (`benchmarks.compile_breakdown`).
    lane_to = followed[h]  # (H,): each human's lane to change to, before aborting
    close_off_lane = close_ahead & (v.lane[None, :] != lane_to[:, None])  # (H, N)
    targets_before = jnp.where(is_human, v.target_lane, followed)  # (N,)
    known_before = ~is_human[None, :] | (np.arange(n)[None, :] > h[:, None])  # (H, N), static
    abort_known = jnp.any(close_off_lane & known_before
                          & (targets_before[None, :] == lane_to[:, None]), axis=-1)  # (H,)
    targets = [followed[i] for i in avs]
    for k, i in enumerate(h):
        abort = abort_known[k]
        for earlier in range(k):  # the humans decided before i in this pass
            abort = abort | (close_off_lane[k, h[earlier]] & (targets[h[earlier]] == lane_to[k]))
        changing = acts[i] & ~on_target[i] & same_road[i]
        new_target = jnp.where(changing & abort, v.lane[i], lane_to[k])
        targets.append(jnp.where(fires[i], mobil_target[k], new_target))
    targets = jnp.stack(targets)

    # Low-level commands on the final targets.
    s_target = control.select_lane(s, targets)
    r_target = control.select_lane(r, targets)
    steering = control.steering_control(s_target, r_target, targets == road.SINE_LANE,
                                        v.heading, v.speed)
    speed_command = control.speed_control(v.target_speed, v.speed)

    # Humans: IDM on the current lane, and on the target lane while changing lanes.
    front, _ = traffic.neighbours(objects, h, targets[h])
    idm_target = traffic.idm_acceleration(me, True, front.object, front.exists)
    idm = jnp.where(v.lane[h] != targets[h], jnp.minimum(idm_current, idm_target), idm_current)
    idm = materialize(jnp.clip(idm, -traffic.ACC_MAX, traffic.ACC_MAX))
    acceleration = jnp.concatenate([speed_command[avs], idm])
    return v.replace(target_lane=targets, timer=timer), steering, acceleration


def heading_trigonometry(heading):
    """(cos, sin) of the (N,) headings, computed once for all their readers (`fusion`)."""
    return tuple(materialize(jnp.stack([jnp.cos(heading), jnp.sin(heading)])))


def substep(vehicles: VehicleState, fleet: Fleet = PAPER_FLEET) -> VehicleState:
    """`Road.act` then `Road.step(dt)`: decisions, integration, lanes, collisions."""
    return substep_with_trigonometry(vehicles, *heading_trigonometry(vehicles.heading),
                                     fleet=fleet)[0]


def substep_with_trigonometry(vehicles: VehicleState, cos_heading, sin_heading,
                              fleet: Fleet = PAPER_FLEET):
    """`substep`, given the headings' (N,) cos and sin; returns (vehicles, cos, sin) after it.

    The decisions and the integration read the headings before the step, the collision test
    after it, which are the next sub-step's: each sub-step evaluates the trigonometry once.
    """
    vehicles, tan_steering, acceleration = decide(vehicles, cos_heading, sin_heading, fleet)
    position, heading, speed, crashed = kinematics.integrate(
        vehicles.position, vehicles.heading, cos_heading, sin_heading, vehicles.speed,
        tan_steering, acceleration, vehicles.crashed, vehicles.impact, vehicles.has_impact, DT)
    timer = jnp.where(fleet.is_human, vehicles.timer + DT, vehicles.timer)  # `IDMVehicle.step`
    lane = road.closest_lane(position, heading)  # `Vehicle.on_state_update`
    cos_heading, sin_heading = heading_trigonometry(heading)

    # The obstacle last, heading 0.
    dtype = position.dtype
    all_position = jnp.concatenate(
        [position, jnp.asarray(sc.OBSTACLE_POSITION, dtype)[None]], axis=0)
    all_cos = jnp.concatenate([cos_heading, jnp.ones((1,), dtype)])
    all_sin = jnp.concatenate([sin_heading, jnp.zeros((1,), dtype)])
    all_speed = jnp.concatenate([speed, jnp.zeros((1,), dtype)])
    intersecting, will_intersect, translation = collision.pair_tests(
        all_position, all_cos, all_sin, all_speed, DT)
    crashed, impact, has_impact = collision.resolve(crashed, intersecting, will_intersect,
                                                    translation)
    vehicles = vehicles.replace(position=position, heading=heading, speed=speed, lane=lane,
                                crashed=crashed, impact=impact, has_impact=has_impact,
                                timer=timer)
    return vehicles, cos_heading, sin_heading


def policy_step(vehicles: VehicleState, actions, fleet: Fleet = PAPER_FLEET) -> VehicleState:
    """One policy step: the meta-actions (C,) (on the paper's road AV 1's and AV 2's), then
    SUBSTEPS sub-steps."""
    vehicles = apply_meta_actions(vehicles, actions, fleet)
    vehicles, _, _ = jax.lax.fori_loop(
        0, sc.SUBSTEPS, lambda _, carry: substep_with_trigonometry(*carry, fleet=fleet),
        (vehicles, *heading_trigonometry(vehicles.heading)))
    return vehicles
