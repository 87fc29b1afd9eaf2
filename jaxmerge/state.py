"""The JAX simulator's state and parameters, as pytrees of fixed shape.

Vehicle slots follow highway-env's `road.vehicles` order (`scenario`): 0 AV 1 (the receiver,
`MDPVehicle`), 1 AV 2 (the sender, `MDPVehicle`), 2-5 the humans (`IDMVehicle`). The
obstacle is a constant of the road (`scenario.OBSTACLE_POSITION`), not part of the state.

Lane ids index `scenario.LANE_INDICES` (the order highway-env's `get_closest_lane_index`
visits lanes): 0 a-b 0, 1 a-b 1, 2 b-c 0, 3 b-c 1, 4 b-c 2 (merge lane), 5 c-d 0, 6 c-d 1,
7 j-k 0 (ramp), 8 k-b 0 (sine ramp).
"""

from __future__ import annotations

import chex
import jax.numpy as jnp
import numpy as np
from flax import struct

from jaxmerge import scenario as sc


@struct.dataclass
class VehicleState:
    """The six vehicles, in slot order. Shapes are for one environment; batches lead.

    Attributes:
        position: (6, 2) world position (m).
        heading: (6,) heading (rad).
        speed: (6,) speed (m/s).
        lane: (6,) int32 current lane id (`Vehicle.lane_index`).
        target_lane: (6,) int32 lane id the controller steers to (`target_lane_index`).
        target_speed: (6,) speed the controller tracks (m/s) (`target_speed`).
        crashed: (6,) bool.
        impact: (6, 2) displacement (m) to apply at the next integration step.
        has_impact: (6,) bool, whether `impact` is pending (highway-env: `impact is not None`).
        timer: (6,) s, MOBIL's lane-change timer (meaningful for the humans only).
    """

    position: chex.Array
    heading: chex.Array
    speed: chex.Array
    lane: chex.Array
    target_lane: chex.Array
    target_speed: chex.Array
    crashed: chex.Array
    impact: chex.Array
    has_impact: chex.Array
    timer: chex.Array


@struct.dataclass
class EnvState:
    """One episode of the intent-merge scenario.

    Attributes:
        vehicles: the six vehicles.
        intent: () int32 index into `scenario.INTENTS`.
        trigger_x: () AV 2's trigger x (m); inf for IDLE.
        sender_fired: () bool, AV 2 has taken its committed action.
        sharing: () bool, whether AV 1 observes the intent.
        step_count: () int32 policy steps taken in this episode.
        merged: () bool, AV 1 has merged.
        merge_step: () int32 policy step of the merge (t_m), -1 before.
        episode_return: () sum of AV 1's rewards so far.
        sender_return: () sum of AV 2's rewards so far (`reward.sender_reward_terms`).
    """

    vehicles: VehicleState
    intent: chex.Array
    trigger_x: chex.Array
    sender_fired: chex.Array
    sharing: chex.Array
    step_count: chex.Array
    merged: chex.Array
    merge_step: chex.Array
    episode_return: chex.Array
    sender_return: chex.Array

    # Convenience views, per vehicle slot (highway-env's order).
    @property
    def position(self):
        return self.vehicles.position

    @property
    def heading(self):
        return self.vehicles.heading

    @property
    def speed(self):
        return self.vehicles.speed

    @property
    def lane(self):
        return self.vehicles.lane

    @property
    def target_lane(self):
        return self.vehicles.target_lane

    @property
    def target_speed(self):
        return self.vehicles.target_speed

    @property
    def crashed(self):
        return self.vehicles.crashed

    @property
    def observed_intent(self):
        """(5,) z^{1<-2}: the intent vector when shared, zeros otherwise."""
        vector = jnp.asarray([sc.INTENT_VECTORS[name] for name in sc.INTENTS])[self.intent]
        return jnp.where(self.sharing, vector, jnp.zeros_like(vector))


@struct.dataclass
class EnvParams:
    """Traced parameters: changing them does not re-compile.

    Attributes:
        sharing: () bool, AV 2 shares its intent (the paper's two scenarios).
        jitter: () bool, `reset` jitters the humans' starts (False gives nominal starts).
        intents: (4,) bool, the intents `reset` draws from (`scenario.INTENTS` order; uniform
            among them, then a trigger uniform over the intent's three): all four is the
            paper's training distribution; one intent trains a receiver on its cases alone
            (`intents_mask`).
    """

    sharing: chex.Array = struct.field(default_factory=lambda: jnp.asarray(True))
    jitter: chex.Array = struct.field(default_factory=lambda: jnp.asarray(True))
    intents: chex.Array = struct.field(
        default_factory=lambda: jnp.ones((len(sc.INTENTS),), bool))


def intents_mask(names) -> np.ndarray:
    """(4,) bool `EnvParams.intents` of intent names (e.g. ["SLOWER"]); an unknown or empty
    list is an error naming the choices."""
    names = list(names)
    unknown = [name for name in names if name not in sc.INTENT_ID]
    if unknown or not names:
        raise ValueError(f"intents must be a non-empty list of {list(sc.INTENTS)}, got {names}")
    return np.isin(np.arange(len(sc.INTENTS)), [sc.INTENT_ID[name] for name in names])
