"""`MultiAgentMerge`: a `Layout` (several senders, several receivers) as a functional JAX env.

    env = MultiAgentMerge(LAYOUTS["two_by_two"])
    params = env.default_params
    obs, state = env.reset(key, params)                    # (K, V, F) observations
    obs, state, reward, terminated, truncated, info = env.step(key, state, actions, params)
    mask = env.avail_actions(state)                        # (K, 5) bool

gymnax-style, with the K receivers (the agents) on the leading axis of every per-agent output:
`actions` (K,) int in highway-env's numbering (0 LANE_LEFT, 1 IDLE, 2 LANE_RIGHT, 3 FASTER,
4 SLOWER), `reward` (K,), `terminated` and `truncated` (K,). The senders are driven by their
committed intents (the paper's sender rule, per sender); their rewards are in
``info["sender_reward"]`` (M,). Vehicle counts are static (one compilation per layout); the
env works on one environment and under `jax.vmap`; `params.sharing` switches sharing without
re-compiling; with `jax_enable_x64` on it runs in float64.

The sub-step is the single-agent one (`dynamics.policy_step`), unrolled over the layout's
vehicle counts through its static `dynamics.Fleet`; on `layout.PAPER` this env reproduces
`IntentMerge`'s episodes bitwise (tests/test_multi_agent.py).

Rules (docs/layouts.md):
- Observation, per receiver: highway-env's `KinematicObservation` (`OBSERVATION_CONFIG`):
  rows [presence, x, y, vx, vy], the receiver itself first (absolute), then up to V - 1
  nearest objects (vehicles and the obstacle) sorted by |distance along the receiver's lane|,
  relative to it, normalised by `FEATURES_RANGE` without clipping; missing rows zeros. With
  sharing, 5 more columns per row: the row's vehicle's intent vector when it is a sender
  (`scenario.INTENT_VECTORS`), zeros for receivers, humans, the obstacle, missing rows, and
  for everyone when sharing is off.
- Reward: the paper's receiver reward (`reward.reward_terms`) per receiver, each from its own
  speed, lane, crash, merge and neighbours; the sender reward (`reward.sender_reward_terms`,
  `scenario.SENDER_REWARD`) per sender.
- Termination (highway-env's multi-agent rule, `IntersectionEnv._is_terminated` and
  `_agent_is_terminal`): a receiver is terminal when it has crashed or passed x = 370 m; the
  episode is terminated when any receiver has crashed or all are past 370 m, truncated after
  20 policy steps. ``terminated[k]`` is receiver k's terminal flag or the episode's
  termination; a sender's crash ends nothing (as in the paper's scenario).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from jaxmerge import control, dynamics, road, traffic
from jaxmerge import scenario as sc
from jaxmerge.env import initial_vehicles
from jaxmerge.layout import Episode, Layout
from jaxmerge.reward import reward_terms, sender_reward_terms
from jaxmerge.state import EnvParams, VehicleState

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
# The highway-env configuration of the same observation (`multi_agent_reference`).
OBSERVATION_CONFIG = {
    "type": "Kinematics", "features": list(KINEMATICS_FEATURES),
    "features_range": {k: list(v) for k, v in FEATURES_RANGE.items()},
    "absolute": False, "normalize": True, "clip": False, "see_behind": True,
    "order": "sorted", "include_obstacles": True,
}

_HIGHWAY = np.isin(np.arange(sc.NUM_LANES), sc.HIGHWAY_LANE_IDS)
_RIGHT_LANE = np.isin(np.arange(sc.NUM_LANES), sc.RIGHT_HIGHWAY_LANE_IDS)
_INTENT_VECTORS = np.array([sc.INTENT_VECTORS[name] for name in sc.INTENTS])  # (4, 5)
_COMMITTED = np.array([sc.COMMITTED_ACTION[name] for name in sc.INTENTS], dtype=np.int32)


@struct.dataclass
class MultiAgentState:
    """One episode of a layout. K receivers, M senders, N vehicles.

    Attributes:
        vehicles: the N vehicles in slot order (receivers, senders, humans).
        intent: (M,) int32 index into `scenario.INTENTS`, per sender.
        trigger_x: (M,) the senders' trigger x (m); inf for IDLE.
        sender_fired: (M,) bool, the sender has taken its committed action.
        sharing: () bool, whether the receivers observe the intents.
        step_count: () int32 policy steps taken.
        merged: (K,) bool, per receiver.
        merge_step: (K,) int32 policy step of each receiver's merge, -1 before.
        episode_return: (K,) sum of each receiver's rewards.
        sender_return: (M,) sum of each sender's rewards.
    """

    vehicles: VehicleState
    intent: jax.Array
    trigger_x: jax.Array
    sender_fired: jax.Array
    sharing: jax.Array
    step_count: jax.Array
    merged: jax.Array
    merge_step: jax.Array
    episode_return: jax.Array
    sender_return: jax.Array


def _lmap(value, lo: float, hi: float):
    """`utils.lmap(v, [lo, hi], [-1, 1])`: -1 + (v - lo) * 2 / (hi - lo), in that order."""
    return -1.0 + (value - lo) * (1.0 - -1.0) / (hi - lo)


def kinematics(position, heading, speed, lane, ego_slots, observed: int, intent_rows=None):
    """highway-env's `KinematicObservation.observe` (`OBSERVATION_CONFIG`) for several egos.

    Args:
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
    cos, sin = jnp.cos(heading), jnp.sin(heading)
    vx, vy = speed * cos, speed * sin
    obstacle = jnp.asarray(sc.OBSTACLE_POSITION, dtype)
    x = jnp.concatenate([position[:, 0], obstacle[:1]])  # (N + 1,)
    y = jnp.concatenate([position[:, 1], obstacle[1:]])
    zero = jnp.zeros((1,), dtype)
    ovx, ovy = jnp.concatenate([vx, zero]), jnp.concatenate([vy, zero])
    presence = jnp.ones((n + 1,), dtype)

    ex, ey = x[ego_slots, None], y[ego_slots, None]  # (E, 1)
    x0 = jnp.asarray(road.LANE_X0, dtype)[lane[ego_slots]][:, None]
    along = (x[None] - x0) - (ex - x0)  # (E, N + 1) `lane_distance_to`
    dx, dy = x[None] - ex, y[None] - ey
    within = jnp.sqrt(dx * dx + dy * dy) < PERCEPTION_DISTANCE
    is_ego = np.arange(n + 1)[None] == ego_slots[:, None]
    is_obstacle = np.arange(n + 1)[None] == n
    keep = within & ~is_ego & (~is_obstacle | (SEE_BEHIND_LIMIT < along))
    key = jnp.where(keep, jnp.abs(along), jnp.inf)
    order = jnp.argsort(key, axis=-1, stable=True)[:, :observed - 1]  # (E, V - 1)
    present = jnp.take_along_axis(keep, order, axis=-1)

    def rows(values, relative):
        others = values[order] - (values[ego_slots][:, None] if relative else 0.0)
        return others

    columns = [jnp.where(present, 1.0, 0.0)]
    ego_columns = [presence[ego_slots]]
    for name, values in (("x", x), ("y", y), ("vx", ovx), ("vy", ovy)):
        lo, hi = FEATURES_RANGE[name]
        columns.append(jnp.where(present, _lmap(rows(values, True), lo, hi), 0.0))
        ego_columns.append(_lmap(values[ego_slots], lo, hi))
    ego_row = jnp.stack(ego_columns, axis=-1)[:, None]  # (E, 1, 5)
    other_rows = jnp.stack(columns, axis=-1)  # (E, V - 1, 5)
    obs = jnp.concatenate([ego_row, other_rows], axis=1)
    if intent_rows is not None:
        extra = jnp.concatenate(
            [intent_rows[ego_slots][:, None],
             jnp.where(present[..., None], intent_rows[order], 0.0)], axis=1)
        obs = jnp.concatenate([obs, extra], axis=-1)
    return obs.astype(jnp.float32)


class MultiAgentMerge:
    """A layout's episodes (module docstring). Static: holds the layout, no state."""

    num_actions = len(sc.ACTIONS)

    def __init__(self, layout: Layout):
        if not isinstance(layout, Layout):
            raise TypeError(f"MultiAgentMerge needs a jaxmerge Layout, got {type(layout)}")
        self.layout = layout
        self.fleet = dynamics.Fleet(layout.target_speeds, layout.num_humans)
        self.num_agents = layout.num_receivers
        self.num_senders = layout.num_senders
        self.obs_shape = (layout.observed_vehicles, OBS_FEATURES)
        starts = layout.starts
        self._lane = np.array([s.lane for s in starts], np.int32)
        self._s = np.array([s.s for s in starts])
        self._speed = np.array([s.speed for s in starts])
        self._s_jitter = np.array([s.s_jitter for s in starts])
        self._speed_jitter = np.array([s.speed_jitter for s in starts])
        m = layout.num_senders
        width = max([len(s.intents) for s in layout.senders] + [1])
        # Per sender: the intents drawn from (ids, padded), their count, and per intent slot
        # the triggers drawn from (padded with inf) and their count (3 for IDLE, as
        # `IntentMerge.reset` draws a trigger index for IDLE too; all of them inf).
        self._intent_choices = np.zeros((m, width), np.int32)
        self._intent_count = np.ones((m,), np.int32)
        self._trigger_table = np.full((m, width, 3), sc.NO_TRIGGER)
        self._trigger_count = np.full((m, width), 3, np.int32)
        for i, sender in enumerate(layout.senders):
            self._intent_count[i] = len(sender.intents)
            for j, name in enumerate(sender.intents):
                self._intent_choices[i, j] = sc.INTENT_ID[name]
                triggers = sender.triggers(name)
                if triggers:
                    if len(triggers) > 3:
                        raise ValueError(f"senders[{i}]: at most 3 triggers per intent")
                    self._trigger_table[i, j, :len(triggers)] = triggers
                    self._trigger_count[i, j] = len(triggers)

    @property
    def default_params(self) -> EnvParams:
        return EnvParams()

    @property
    def agents(self) -> tuple[str, ...]:
        return tuple(f"receiver_{k}" for k in range(self.num_agents))

    # ------------------------------------------------------------------------------ resets
    def start(self, vehicles: VehicleState, intent, trigger_x, sharing):
        """(obs, state) from placed vehicles, the senders' (M,) intent ids and trigger x."""
        dtype = vehicles.speed.dtype
        k, m = self.num_agents, self.num_senders
        state = MultiAgentState(
            vehicles=vehicles, intent=jnp.asarray(intent, jnp.int32).reshape(m),
            trigger_x=jnp.asarray(trigger_x, dtype).reshape(m),
            sender_fired=jnp.zeros((m,), bool), sharing=jnp.asarray(sharing, bool),
            step_count=jnp.asarray(0, jnp.int32), merged=jnp.zeros((k,), bool),
            merge_step=jnp.full((k,), -1, jnp.int32), episode_return=jnp.zeros((k,), dtype),
            sender_return=jnp.zeros((m,), dtype))
        return self.observe(state), state

    def start_values(self, key, jitter):
        """(s (N,) m, speed (N,) m/s) per slot: the nominal starts, jittered from `key` unless
        `jitter` (() bool) is off. The humans' jitter is drawn as `IntentMerge` draws its
        humans' (so `PAPER` gives the same starts from the same key); the receivers' and
        senders' only where the layout gives them some."""
        s_key, v_key = jax.random.split(key)
        dtype = jnp.asarray(0.0).dtype
        s = jnp.asarray(self._s, dtype)
        speed = jnp.asarray(self._speed, dtype)
        c, h = self.layout.num_controlled, self.layout.num_humans
        ds = jax.random.uniform(s_key, (h,), dtype, -self._s_jitter[c:], self._s_jitter[c:])
        dv = jax.random.uniform(v_key, (h,), dtype, -self._speed_jitter[c:],
                                self._speed_jitter[c:])
        s = s.at[c:].add(jnp.where(jitter, ds, 0.0))
        speed = speed.at[c:].add(jnp.where(jitter, dv, 0.0))
        if np.any(self._s_jitter[:c]) or np.any(self._speed_jitter[:c]):
            cs_key, cv_key = jax.random.split(jax.random.fold_in(key, 1))
            ds = jax.random.uniform(cs_key, (c,), dtype, -self._s_jitter[:c],
                                    self._s_jitter[:c])
            dv = jax.random.uniform(cv_key, (c,), dtype, -self._speed_jitter[:c],
                                    self._speed_jitter[:c])
            s = s.at[:c].add(jnp.where(jitter, ds, 0.0))
            speed = speed.at[:c].add(jnp.where(jitter, dv, 0.0))
        return s, speed

    def jittered_start(self, key, intent, trigger_x, params: EnvParams):
        """(obs, state): the senders' given (M,) intent ids and trigger x, the starts jittered
        (unless `params.jitter` is off) as `start_values` draws them."""
        s, speed = self.start_values(key, params.jitter)
        vehicles = initial_vehicles(self._lane, s, speed, self.fleet)
        return self.start(vehicles, intent, trigger_x, params.sharing)

    def start_episode(self, key, intents, triggers, sharing: bool, jitter: bool = True
                      ) -> Episode:
        """The `layout.Episode` of `jittered_start`'s start from `key` (host side): the same
        s (m) and speeds (m/s), the default dtype's values as floats, so that highway-env's
        reference (`MultiAgentMergeEnv(layout, episode=...)`) and `reset_to` start where
        `jittered_start` does (jitted, up to 1 ulp of a position: XLA orders its sums
        differently). `intents`: (M,) names; `triggers`: (M,) x (m), None for IDLE."""
        s, speed = jax.device_get(self.start_values(key, jnp.asarray(jitter)))
        return Episode(intents=tuple(intents),
                       triggers=tuple(None if t is None else float(t) for t in triggers),
                       sharing=bool(sharing), lanes=tuple(int(v) for v in self._lane),
                       longitudinal=tuple(float(v) for v in s),
                       speeds=tuple(float(v) for v in speed))

    def draw_intents(self, intent_key, trigger_key):
        """(M,) intent ids and (M,) trigger x drawn as the layout says: per sender, its intent
        uniformly over its allowed ones, then the trigger uniformly over that intent's
        (`IntentMerge.reset`'s draws on `PAPER`)."""
        m = self.num_senders
        rows = jnp.arange(m)
        slot = jax.random.randint(intent_key, (m,), 0, jnp.asarray(self._intent_count))
        intent = jnp.asarray(self._intent_choices)[rows, slot]
        trigger_index = jax.random.randint(trigger_key, (m,), 0,
                                           jnp.asarray(self._trigger_count)[rows, slot])
        trigger_x = jnp.asarray(self._trigger_table)[rows, slot, trigger_index]
        return intent, trigger_x

    def reset(self, key, params: EnvParams):
        """A start from the layout's distribution. Returns (obs (K, V, F), state).

        The key is split as `IntentMerge.reset` splits it (intent, trigger, start)."""
        intent_key, trigger_key, start_key = jax.random.split(key, 3)
        intent, trigger_x = self.draw_intents(intent_key, trigger_key)
        return self.jittered_start(start_key, intent, trigger_x, params)

    def reset_to(self, episode: Episode):
        """The start of an explicit `layout.Episode` (host side; its own `sharing` applies)."""
        if not isinstance(episode, Episode):
            raise TypeError(f"reset_to needs a jaxmerge.layout Episode, got {type(episode)}")
        if len(episode.lanes) != self.layout.num_vehicles:
            raise ValueError(f"the episode has {len(episode.lanes)} vehicles, the layout "
                             f"{self.layout.num_vehicles}")
        dtype = jnp.asarray(0.0).dtype
        vehicles = initial_vehicles(np.asarray(episode.lanes),
                                    jnp.asarray(episode.longitudinal, dtype),
                                    jnp.asarray(episode.speeds, dtype), self.fleet)
        intent = np.array([sc.INTENT_ID[name] for name in episode.intents], np.int32)
        return self.start(vehicles, intent, np.array(episode.trigger_x), episode.sharing)

    # ------------------------------------------------------------------------------ observe
    def intent_rows(self, state: MultiAgentState):
        """(N + 1, 5) the intent columns per object: senders' vectors when shared, else 0."""
        n, c = self.layout.num_vehicles, self.layout.num_controlled
        dtype = state.vehicles.speed.dtype
        vectors = jnp.asarray(_INTENT_VECTORS, dtype)[state.intent]  # (M, 5)
        vectors = jnp.where(state.sharing, vectors, 0.0)
        rows = jnp.zeros((n + 1, INTENT_COLUMNS), dtype)
        return rows.at[self.num_agents:c].set(vectors)

    def observe(self, state: MultiAgentState):
        """(K, V, 10) float32: each receiver's Kinematics rows with the intent columns."""
        v = state.vehicles
        return kinematics(v.position, v.heading, v.speed, v.lane, self.layout.receiver_slots,
                          self.layout.observed_vehicles, self.intent_rows(state))

    def avail_actions(self, state: MultiAgentState):
        """(K, 5) bool: `DiscreteMetaAction.get_available_actions` per receiver.

        IDLE always; LANE_LEFT / LANE_RIGHT when a side lane of the receiver's current lane
        on its road (`RoadNetwork.side_lanes`) is reachable from its position; FASTER /
        SLOWER unless its target speed is the highest / lowest. An unavailable action is
        still accepted by `step` (highway-env's `act` applies it; it changes nothing there
        but the speed target at the edges, which it clips)."""
        v = state.vehicles
        k = self.num_agents
        s, r = road.local_coordinates(v.position[:k])
        reachable = road.reachable(s, r)  # (K, 9)
        side = jnp.asarray(road.SIDE_LANES)[v.lane[:k]]  # (K, 2)
        ok = [jnp.take_along_axis(reachable, jnp.maximum(side[:, i:i + 1], 0), axis=-1)[:, 0]
              & (side[:, i] >= 0) for i in (0, 1)]
        speeds = self.layout.receiver_target_speeds
        index = control.speed_to_index(v.target_speed[:k], speeds)
        mask = jnp.stack([ok[0], jnp.ones((k,), bool), ok[1], index < len(speeds) - 1,
                          index > 0], axis=-1)
        return mask

    # ------------------------------------------------------------------------------ step
    def sender_actions(self, state: MultiAgentState):
        """(M,) the senders' actions this policy step (the paper's rule per sender), and which
        fire: the committed action at the first step with x >= trigger, IDLE otherwise."""
        x = state.vehicles.position[self.layout.sender_slots, 0]
        fire = ~state.sender_fired & (x >= state.trigger_x)
        action = jnp.where(fire, jnp.asarray(_COMMITTED)[state.intent], sc.ACTION_ID["IDLE"])
        return action, fire

    def transition(self, state: MultiAgentState, actions):
        """One policy step without auto-reset: (obs, state, reward (K,), terminated (K,),
        truncated (K,), info)."""
        k = self.num_agents
        actions = jnp.asarray(actions, jnp.int32).reshape(k)
        sender, fire = self.sender_actions(state)
        vehicles = dynamics.policy_step(state.vehicles, jnp.concatenate([actions, sender]),
                                        self.fleet)
        step_count = state.step_count + 1

        lane = vehicles.lane[:k]
        merged_now = ~state.merged & jnp.asarray(_HIGHWAY)[lane]
        front, rear, gaps = self._neighbours(vehicles)
        terms = reward_terms(
            jnp, speed=vehicles.speed[:k], on_right_lane=jnp.asarray(_RIGHT_LANE)[lane],
            crashed=vehicles.crashed[:k], merged_now=merged_now, merge_step=step_count,
            has_front=front, front_gap=gaps["front_gap"], has_rear=rear,
            rear_gap=gaps["rear_gap"], rear_speed=gaps["rear_speed"])
        reward = sum(terms.values())
        slots = self.layout.sender_slots
        sender_terms = sender_reward_terms(jnp, speed=vehicles.speed[slots],
                                           crashed=vehicles.crashed[slots])
        sender_reward = sum(sender_terms.values())

        crashed = vehicles.crashed[:k]
        arrived = vehicles.position[:k, 0] > sc.TERMINAL_X
        agent_terminal = crashed | arrived
        episode_terminated = jnp.any(crashed) | jnp.all(arrived)
        episode_truncated = (step_count >= sc.MAX_EPISODE_STEPS) & ~episode_terminated
        terminated = agent_terminal | episode_terminated
        truncated = jnp.broadcast_to(episode_truncated, (k,)) & ~terminated

        state = state.replace(
            vehicles=vehicles, sender_fired=state.sender_fired | fire, step_count=step_count,
            merged=state.merged | merged_now,
            merge_step=jnp.where(merged_now, step_count, state.merge_step),
            episode_return=state.episode_return + reward,
            sender_return=state.sender_return + sender_reward)
        nan = jnp.asarray(jnp.nan, reward.dtype)
        info = {
            "rewards": terms,
            "sender_reward": sender_reward,
            "sender_rewards": sender_terms,
            "sender_action": sender,
            "agents_terminated": agent_terminal,
            "episode_terminated": episode_terminated,
            "episode_truncated": episode_truncated,
            "merged_now": merged_now,
            "merged": state.merged,
            "merge_step": state.merge_step,
            "front_gap": jnp.where(merged_now & front, gaps["front_gap"], nan),
            "rear_gap": jnp.where(merged_now & rear, gaps["rear_gap"], nan),
            "front_speed": jnp.where(merged_now & front, gaps["front_speed"], nan),
            "rear_speed": jnp.where(merged_now & rear, gaps["rear_speed"], nan),
            "speed_at_merge": jnp.where(merged_now, vehicles.speed[:k], nan),
            "crashed": crashed,
            "sender_crashed": vehicles.crashed[slots],
        }
        return self.observe(state), state, reward, terminated, truncated, info

    def _neighbours(self, vehicles: VehicleState):
        """Each receiver's front and rear neighbours on its lane, and the gaps to them (m)."""
        v = vehicles
        k = self.num_agents
        objects = traffic.make_objects(v.position, *dynamics.heading_trigonometry(v.heading),
                                       v.speed, v.target_speed, v.lane)
        slots = self.layout.receiver_slots
        front, rear = traffic.neighbours(objects, slots, v.lane[:k])
        me = traffic.select(objects, slots)
        x0 = me.lane_x0
        gaps = {
            "front_gap": (front.object.x - x0) - (me.x - x0),
            "rear_gap": -((rear.object.x - x0) - (me.x - x0)),
            "front_speed": front.object.speed,
            "rear_speed": rear.object.speed,
        }
        return front.exists, rear.exists, gaps

    def step(self, key, state: MultiAgentState, actions, params: EnvParams):
        """One policy step with auto-reset where the episode ends (terminated or truncated).
        `info` adds `final_obs` and `final_avail_actions` (K, 5) (the observation and action
        masks of the state the step reached, before any reset: what a truncated episode
        bootstraps from), `done` (the episode's) and the finished episode's totals."""
        obs, next_state, reward, terminated, truncated, info = self.transition(state, actions)
        reset_obs, reset_state = self.reset(key, params)
        done = info["episode_terminated"] | info["episode_truncated"]
        info = dict(info, final_obs=obs, final_avail_actions=self.avail_actions(next_state),
                    done=done, episode_return=next_state.episode_return,
                    episode_sender_return=next_state.sender_return,
                    episode_length=next_state.step_count,
                    episode_crashed=next_state.vehicles.crashed[:self.num_agents],
                    episode_merged=next_state.merged)
        state = jax.tree.map(lambda a, b: jnp.where(done, a, b), reset_state, next_state)
        obs = jnp.where(done, reset_obs, obs)
        return obs, state, reward, terminated, truncated, info


# --------------------------------------------------------------------------------------------
# A receiver's episode figures, as the evaluators count them.
# --------------------------------------------------------------------------------------------
def receiver_totals(num_receivers: int, num_vehicles: int) -> dict[str, jax.Array]:
    """The figures of an episode before its first step (`count_step`): per receiver "return"
    (K,) float32, "length" (K,) int32, "crashed" and "merged" (K,) bool; "vehicle_crashed"
    (N,) bool."""
    k = num_receivers
    return {"return": jnp.zeros((k,), jnp.float32), "length": jnp.zeros((k,), jnp.int32),
            "crashed": jnp.zeros((k,), bool), "merged": jnp.zeros((k,), bool),
            "vehicle_crashed": jnp.zeros((num_vehicles,), bool)}


def count_step(totals: dict, active, state: MultiAgentState, reward, terminated, truncated,
               info) -> tuple[dict, jax.Array]:
    """One policy step of `receiver_totals`, from `transition`'s outputs (`state` the one
    it reached) and `active` (K,), the receivers active before it. Returns (totals, active
    after the step).

    A receiver is active up to and including its own terminal step or the episode's end; its
    "return" sums its rewards while active, "length" counts those steps, "crashed" says it
    crashed while active, "merged" that it ended its last active step on a highway lane (lane
    0 or 1 of a-b, b-c or c-d) without crashing. "vehicle_crashed" (N,) marks the slots that
    crashed while any receiver was active (a collision crashes both of its vehicles)."""
    k = active.shape[0]
    on_highway = jnp.asarray(_HIGHWAY)[state.vehicles.lane[:k]]
    totals = {
        "return": totals["return"] + jnp.where(active, reward, 0.0),
        "length": totals["length"] + active.astype(jnp.int32),
        "crashed": totals["crashed"] | (active & info["crashed"]),
        "merged": jnp.where(active, on_highway & ~info["crashed"], totals["merged"]),
        "vehicle_crashed": totals["vehicle_crashed"] | (jnp.any(active)
                                                        & state.vehicles.crashed),
    }
    return totals, active & ~(terminated | truncated)
