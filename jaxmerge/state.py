"""The JAX simulator's state and parameters, as pytrees of fixed shape.

Vehicle slots follow highway-env's `road.vehicles` order (`layout`): the receivers, the
senders, the humans; on the paper's layout 0 AV 1 (the receiver, `MDPVehicle`), 1 AV 2 (the
sender, `MDPVehicle`), 2-5 the humans (`IDMVehicle`). The obstacle is a constant of the road
(`scenario.OBSTACLE_POSITION`), not part of the state.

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
    """The N vehicles, in slot order (six on the paper's layout). Shapes are for one
    environment; batches lead.

    Attributes:
        position: (N, 2) world position (m).
        heading: (N,) heading (rad).
        speed: (N,) speed (m/s).
        lane: (N,) int32 current lane id (`Vehicle.lane_index`).
        target_lane: (N,) int32 lane id the controller steers to (`target_lane_index`).
        target_speed: (N,) speed the controller tracks (m/s) (`target_speed`).
        crashed: (N,) bool.
        impact: (N, 2) displacement (m) to apply at the next integration step.
        has_impact: (N,) bool, whether `impact` is pending (highway-env: `impact is not None`).
        timer: (N,) s, MOBIL's lane-change timer (meaningful for the humans only).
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
    """One episode of a layout: K receivers, M senders, N vehicles.

    The layout env (`env.MultiAgentMerge`) keeps the per-receiver fields as (K,) and the
    per-sender ones as (M,); its single-receiver view (`env.IntentMerge`, the paper's scenario)
    keeps them as () (its one receiver, AV 1, and its one sender, AV 2).

    Attributes:
        vehicles: the N vehicles in slot order (receivers, senders, humans).
        intent: (M,) int32 index into `scenario.INTENTS`, per sender.
        trigger_x: (M,) the senders' trigger x (m); inf for IDLE.
        sender_fired: (M,) bool, the sender has taken its committed action.
        sharing: () bool, whether the receivers observe the intents.
        step_count: () int32 policy steps taken in this episode.
        merged: (K,) bool, the receiver has merged.
        merge_step: (K,) int32 policy step of the receiver's merge (t_m), -1 before.
        episode_return: (K,) sum of each receiver's rewards so far.
        sender_return: (M,) sum of each sender's rewards so far (`reward.sender_reward_terms`).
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
        """(5,) z^{1<-2} (per sender: (M, 5)): the intent vector when shared, zeros otherwise."""
        vector = jnp.asarray([sc.INTENT_VECTORS[name] for name in sc.INTENTS])[self.intent]
        return jnp.where(self.sharing, vector, jnp.zeros_like(vector))


@struct.dataclass
class EnvParams:
    """Traced parameters: changing them does not re-compile.

    Attributes:
        sharing: () bool, AV 2 shares its intent (the paper's two scenarios).
        jitter: () bool, `reset` jitters the humans' starts (False gives nominal starts).
        intents: (4,) bool, the intents `reset` draws from (`scenario.INTENTS` order; each
            sender uniformly among those of its own that are allowed here, then a trigger
            uniformly over the intent's): all four is the paper's training distribution; one
            intent trains a receiver on its cases alone (`intents_mask`). A sender none of
            whose intents is allowed draws from its own.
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
