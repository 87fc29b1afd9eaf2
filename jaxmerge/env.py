"""The simulator: a `Layout`'s episodes as a functional JAX env, and the paper's single-receiver
view of it.

    env = MultiAgentMerge(LAYOUTS["two_by_two"])           # any layout, K receivers
    params = env.default_params
    obs, state = env.reset(key, params)                    # (K, *layout.obs_shape)
    obs, state, reward, terminated, truncated, info = env.step(key, state, actions, params)
    mask = env.avail_actions(state)                        # (K, 5) bool

    env = IntentMerge()                                    # the paper's scenario, one receiver
    obs, state = env.reset(key, params)                    # (29,) observation
    obs, state = env.reset_case(key, case_index, params)    # a jittered start of CASES[i]
    obs, state = env.reset_to(scenario)                     # an explicit Scenario (host side)
    obs, state, reward, terminated, truncated, info = env.step(key, state, action, params)

gymnax-style. `MultiAgentMerge` puts the K receivers (the agents) on the leading axis of every
per-agent output: `actions` (K,) int in highway-env's numbering (0 LANE_LEFT, 1 IDLE,
2 LANE_RIGHT, 3 FASTER, 4 SLOWER), `reward` (K,), `terminated` and `truncated` (K,). The
senders are driven by their committed intents (the paper's sender rule, per sender); their
rewards are in ``info["sender_reward"]`` (M,). Vehicle counts are static (one compilation per
layout); the env works on one environment and under `jax.vmap`; `params.sharing` switches
sharing without re-compiling; with `jax_enable_x64` on it runs in float64.

`IntentMerge` is `MultiAgentMerge` on the paper's layout with the paper's observation
(`layout.PAPER_SINGLE`), seen through its one receiver: the same episodes, scalars where the layout
env has (1,) axes, `EnvState` with () per-receiver and per-sender fields.

`step` auto-resets: where the episode ends, the returned obs and state are a new episode's,
and `info` holds the finished episode's last observation and totals. `transition` is the same
step without the reset (deterministic; what the parity tests compare with highway-env).

Rules (docs/layouts.md):
- Observation, per receiver (`jaxmerge.observation`, `Layout.observation`): "kinematics",
  highway-env's `KinematicObservation` rows [presence, x, y, vx, vy], the receiver itself
  first (absolute), then up to V - 1 nearest objects (vehicles and the obstacle) sorted by
  |distance along the receiver's lane|, relative to it, normalised by `FEATURES_RANGE` without
  clipping; missing rows zeros; with sharing, 5 more columns per row: the row's vehicle's
  intent vector when it is a sender (`scenario.INTENT_VECTORS`), zeros otherwise. Or "paper":
  every vehicle's [x, y, vx, vy] in slot order, then the senders' intent vectors (zeros when
  not shared).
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

from jaxmerge import control, dynamics, road, traffic
from jaxmerge import scenario as sc
from jaxmerge.layout import PAPER_SINGLE, Episode, Layout
from jaxmerge.observation import INTENT_COLUMNS, kinematic_rows, observe
from jaxmerge.reward import reward_terms, sender_reward_terms
from jaxmerge.state import EnvParams, EnvState, VehicleState

_HIGHWAY = np.isin(np.arange(sc.NUM_LANES), sc.HIGHWAY_LANE_IDS)
_RIGHT_LANE = np.isin(np.arange(sc.NUM_LANES), sc.RIGHT_HIGHWAY_LANE_IDS)
_INTENT_VECTORS = np.array([sc.INTENT_VECTORS[name] for name in sc.INTENTS])  # (4, 5)
_COMMITTED = np.array([sc.COMMITTED_ACTION[name] for name in sc.INTENTS], dtype=np.int32)


def initial_vehicles(lane, s, speed, fleet: dynamics.Fleet = dynamics.PAPER_FLEET
                     ) -> VehicleState:
    """The vehicles as highway-env creates them: (N,) lane ids, s (m) on them, speeds (m/s);
    `fleet` (static) says which slots are meta-action vehicles (the paper's six by default).

    Position `lane.position(s, 0)`, heading 0, lane = `get_closest_lane_index`, target lane =
    that lane, target speed = the speed (MDP vehicles: snapped to their nearest target
    speed), MOBIL timer = (x + y) pi mod 1 s (`IDMVehicle.__init__`).
    """
    lane = jnp.asarray(lane, jnp.int32)
    s = jnp.asarray(s, dtype=jnp.asarray(0.0).dtype)
    speed = jnp.asarray(speed, dtype=s.dtype)
    x0 = jnp.asarray(road.LANE_X0, s.dtype)[lane]
    y0 = jnp.asarray(road.LANE_Y0, s.dtype)[lane]
    y = y0 + jnp.where(lane == road.SINE_LANE, road.sine_offset(s), 0.0)
    position = jnp.stack([x0 + s, y], axis=-1)
    heading = jnp.zeros_like(s)
    target_speed = speed
    n = fleet.num_vehicles
    for slot, speeds in enumerate(fleet.target_speeds):
        index = control.speed_to_index(speed[slot], speeds)
        target_speed = target_speed.at[slot].set(jnp.asarray(speeds, s.dtype)[index])
    timer = jnp.where(fleet.is_human,
                      jnp.remainder((position[:, 0] + position[:, 1]) * np.pi,
                                    traffic.LANE_CHANGE_DELAY), 0.0)
    current = road.closest_lane(position, heading)
    return VehicleState(position=position, heading=heading, speed=speed, lane=current,
                        target_lane=current, target_speed=target_speed,
                        crashed=jnp.zeros(n, bool),
                        impact=jnp.zeros((n, 2), s.dtype),
                        has_impact=jnp.zeros(n, bool), timer=timer)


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
        self.obs_shape = layout.obs_shape
        starts = layout.starts
        self._lane = np.array([s.lane for s in starts], np.int32)
        self._s = np.array([s.s for s in starts])
        self._speed = np.array([s.speed for s in starts])
        self._s_jitter = np.array([s.s_jitter for s in starts])
        self._speed_jitter = np.array([s.speed_jitter for s in starts])
        m = layout.num_senders
        width = max([len(s.intents) for s in layout.senders] + [1])
        # Per sender: the intents drawn from (ids, padded), their count, and per intent slot
        # the triggers drawn from (padded with inf) and their count (3 for IDLE: the paper's
        # draw takes a trigger index for IDLE too; all of them inf).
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
        self._case_intents, self._case_triggers = layout.case_arrays()  # (C, M) each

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
        state = EnvState(
            vehicles=vehicles, intent=jnp.asarray(intent, jnp.int32).reshape(m),
            trigger_x=jnp.asarray(trigger_x, dtype).reshape(m),
            sender_fired=jnp.zeros((m,), bool), sharing=jnp.asarray(sharing, bool),
            step_count=jnp.asarray(0, jnp.int32), merged=jnp.zeros((k,), bool),
            merge_step=jnp.full((k,), -1, jnp.int32), episode_return=jnp.zeros((k,), dtype),
            sender_return=jnp.zeros((m,), dtype))
        return self.observe(state), state

    def start_values(self, key, jitter):
        """(s (N,) m, speed (N,) m/s) per slot: the nominal starts, jittered from `key` unless
        `jitter` (() bool) is off. The humans' s and speed jitters are drawn from the two halves
        of `key` (the paper's draw); the receivers' and senders' from a fold of it, and only
        where the layout gives them some (so adding none keeps every human's draw)."""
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

    def draw_intents(self, intent_key, trigger_key, allowed_intents=None):
        """(M,) intent ids and (M,) trigger x drawn as the layout says: per sender, its intent
        uniformly over its own (those of them in `allowed_intents`, `EnvParams.intents`, when
        that leaves any), then the trigger uniformly over that intent's."""
        m = self.num_senders
        rows = jnp.arange(m)
        choices = jnp.asarray(self._intent_choices)
        count = jnp.asarray(self._intent_count)
        own = np.arange(choices.shape[1])[None] < self._intent_count[:, None]  # (M, width)
        slot = jax.random.randint(intent_key, (m,), 0, count)
        if allowed_intents is not None:
            allowed = own & jnp.asarray(allowed_intents)[choices]
            allowed = jnp.where(jnp.any(allowed, axis=-1, keepdims=True), allowed, own)
            # Every own intent allowed: exactly the draw there is without a mask. A `cond`, not
            # a `where`: with `params` shared by a batch the masked draw is then not computed
            # at every auto-reset (it cost a layout's rollout 10-15 % of its steps/s).
            slot = jax.lax.cond(
                jnp.all(allowed == own), lambda: slot, lambda: jnp.where(
                    jnp.all(allowed == own, axis=-1), slot, jax.random.categorical(
                        intent_key, jnp.where(allowed, 0.0, -jnp.inf), axis=-1)))
        intent = choices[rows, slot]
        trigger_index = jax.random.randint(trigger_key, (m,), 0,
                                           jnp.asarray(self._trigger_count)[rows, slot])
        trigger_x = jnp.asarray(self._trigger_table)[rows, slot, trigger_index]
        return intent, trigger_x

    def reset(self, key, params: EnvParams):
        """A start from the layout's distribution. Returns (obs (K, *obs_shape), state).

        The key is split in three: the intents, the triggers, the start."""
        intent_key, trigger_key, start_key = jax.random.split(key, 3)
        intent, trigger_x = self.draw_intents(intent_key, trigger_key, params.intents)
        return self.jittered_start(start_key, intent, trigger_x, params)

    def reset_case(self, key, case_index, params: EnvParams):
        """A (jittered, unless `params.jitter` is off) start of the senders' case
        `layout.cases[case_index]` (traceable index). Returns (obs (K, *obs_shape), state)."""
        case_index = jnp.asarray(case_index, jnp.int32)
        return self.jittered_start(key, jnp.asarray(self._case_intents)[case_index],
                                   jnp.asarray(self._case_triggers)[case_index], params)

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
    def intent_rows(self, state: EnvState):
        """(N + 1, 5) the intent columns per object: senders' vectors when shared, else 0."""
        n, c = self.layout.num_vehicles, self.layout.num_controlled
        dtype = state.vehicles.speed.dtype
        vectors = jnp.asarray(_INTENT_VECTORS, dtype)[state.intent]  # (M, 5)
        vectors = jnp.where(state.sharing, vectors, 0.0)
        rows = jnp.zeros((n + 1, INTENT_COLUMNS), dtype)
        return rows.at[self.num_agents:c].set(vectors)

    def observe(self, state: EnvState):
        """(K, *layout.obs_shape) float32: each receiver's observation (module docstring)."""
        v = state.vehicles
        if self.layout.observation == "paper":
            vectors = jnp.asarray(_INTENT_VECTORS, v.speed.dtype)[state.intent]  # (M, 5)
            shared = jnp.where(state.sharing, vectors, 0.0).reshape(-1)
            return observe(jnp, v.position, v.heading, v.speed, shared)[None]
        return kinematic_rows(jnp, v.position, v.heading, v.speed, v.lane,
                              self.layout.receiver_slots, self.layout.observed_vehicles,
                              self.intent_rows(state))

    def avail_actions(self, state: EnvState):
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
    def sender_actions(self, state: EnvState):
        """(M,) the senders' actions this policy step (the paper's rule per sender), and which
        fire: the committed action at the first step with x >= trigger, IDLE otherwise."""
        x = state.vehicles.position[self.layout.sender_slots, 0]
        fire = ~state.sender_fired & (x >= state.trigger_x)
        action = jnp.where(fire, jnp.asarray(_COMMITTED)[state.intent], sc.ACTION_ID["IDLE"])
        return action, fire

    def transition(self, state: EnvState, actions):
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

    def step(self, key, state: EnvState, actions, params: EnvParams):
        """One policy step with auto-reset where the episode ends (terminated or truncated).
        `info` adds `final_obs` and `final_avail_actions` (K, 5) (the observation and action
        masks of the state the step reached, before any reset: what a truncated episode
        bootstraps from), `done` (the episode's) and the finished episode's totals."""
        return self.auto_reset(self.transition(state, actions), self.reset(key, params))

    def auto_reset(self, transition, reset):
        """`auto_reset` for this layout: `step` is `auto_reset(transition(state, actions),
        reset(key, params))`; an env that starts its episodes otherwise (e.g. with a chosen
        senders' case) passes its own reset."""
        info = transition[-1]
        return auto_reset(transition, reset,
                          done=info["episode_terminated"] | info["episode_truncated"],
                          receivers=np.s_[:self.num_agents],
                          final_avail_actions=self.avail_actions(transition[1]))


def auto_reset(transition, reset, done, receivers, **extra_info):
    """gymnax's auto-reset: `transition`'s outputs where the episode goes on (`done` False),
    `reset`'s (obs, state) where it ended. `info` gains `extra_info`, `final_obs` (the last
    observation of the finished episode), `done` and the finished episode's totals:
    `episode_return`, `episode_sender_return`, `episode_length`, `episode_crashed` (the
    `receivers` slots' crash flags) and `episode_merged`."""
    obs, next_state, reward, terminated, truncated, info = transition
    reset_obs, reset_state = reset
    info = dict(info, **extra_info, final_obs=obs, done=done,
                episode_return=next_state.episode_return,
                episode_sender_return=next_state.sender_return,
                episode_length=next_state.step_count,
                episode_crashed=next_state.vehicles.crashed[receivers],
                episode_merged=next_state.merged)
    state = jax.tree.map(lambda a, b: jnp.where(done, a, b), reset_state, next_state)
    obs = jnp.where(done, reset_obs, obs)
    return obs, state, reward, terminated, truncated, info


# The `EnvState` fields that hold one value per receiver or per sender: (1,) in the layout env
# on the paper's layout, () in `IntentMerge`.
_PER_AGENT_FIELDS = ("intent", "trigger_x", "sender_fired", "merged", "merge_step",
                     "episode_return", "sender_return")
# The layout env's info keys with no single-receiver meaning (the episode's flags are the
# receiver's own), and the one named otherwise in the paper's view.
_LAYOUT_ONLY_INFO = ("agents_terminated", "episode_terminated", "episode_truncated")


def as_layout_state(state: EnvState) -> EnvState:
    """`IntentMerge`'s state (() per-receiver and per-sender fields) as the state of
    `MultiAgentMerge(PAPER_SINGLE)` ((1,) fields); `as_single_state` undoes it."""
    return state.replace(**{name: getattr(state, name)[None] for name in _PER_AGENT_FIELDS})


def as_single_state(state: EnvState) -> EnvState:
    """A `MultiAgentMerge(PAPER_SINGLE)` state ((1,) fields; leading batch axes allowed) as
    `IntentMerge`'s (() fields)."""
    return state.replace(**{name: getattr(state, name)[..., 0] for name in _PER_AGENT_FIELDS})


class IntentMerge:
    """The paper's scenario (module docstring): `MultiAgentMerge(PAPER_SINGLE)` through its one
    receiver, AV 1. Static: holds no state.

    Observations are (29,) float32 (`observation.observe`), actions and rewards scalars, the
    state an `EnvState` with () per-receiver and per-sender fields; `params.sharing` switches
    the paper's two scenarios without re-compiling."""

    num_actions = len(sc.ACTIONS)
    obs_dim = sc.OBS_DIM
    layout = PAPER_SINGLE

    def __init__(self):
        self.env = MultiAgentMerge(PAPER_SINGLE)

    @property
    def default_params(self) -> EnvParams:
        return EnvParams()

    @staticmethod
    def _single(obs, state):
        return obs[0], as_single_state(state)

    # ------------------------------------------------------------------------------ resets
    def start(self, vehicles: VehicleState, intent, trigger_x, sharing):
        """(obs, state): an episode from placed vehicles (`initial_vehicles`), AV 2's intent
        index, trigger x (m; inf for IDLE) and whether it is shared (traceable)."""
        return self._single(*self.env.start(vehicles, intent, trigger_x, sharing))

    def reset(self, key, params: EnvParams):
        """A start from the training distribution: intent uniform over the four (or over
        `params.intents`), trigger uniform over its three, humans jittered (unless
        `params.jitter` is off). Returns (obs, state)."""
        return self._single(*self.env.reset(key, params))

    def reset_case(self, key, case_index, params: EnvParams):
        """A (jittered, unless `params.jitter` is off) start of `scenario.CASES[case_index]`."""
        return self._single(*self.env.reset_case(key, case_index, params))

    def reset_to(self, scenario: sc.Scenario, params: EnvParams | None = None):
        """The start of an explicit `Scenario` (host side; its own `sharing` applies)."""
        if not isinstance(scenario, sc.Scenario):
            raise TypeError(f"reset_to needs a jaxmerge Scenario, got {type(scenario)}")
        del params  # the scenario fixes everything; kept for the gymnax-style signature
        return self._single(*self.env.reset_to(Episode(
            intents=(scenario.intent,), triggers=(scenario.trigger,), sharing=scenario.sharing,
            lanes=scenario.lanes, longitudinal=scenario.longitudinal, speeds=scenario.speeds)))

    # ------------------------------------------------------------------------------ step
    def observe(self, state: EnvState):
        """(29,) float32 observation (`jaxmerge.observation.observe`)."""
        return self.env.observe(as_layout_state(state))[0]

    def sender_action(self, state: EnvState):
        """AV 2's action this policy step and whether it fires: the committed one at the
        first step with x >= trigger, IDLE otherwise."""
        action, fire = self.env.sender_actions(as_layout_state(state))
        return action[0], fire[0]

    def transition(self, state: EnvState, action):
        """One policy step without auto-reset: (obs, state, reward, terminated, truncated, info).

        `reward` is AV 1's; `info["sender_reward"]` is AV 2's (`reward.sender_reward_terms`),
        `info["sender_rewards"]` its terms, and `state.sender_return` their running sum;
        `info["crashed"]` and `info["av2_crashed"]` say whether AV 1 and AV 2 have crashed."""
        obs, state, reward, terminated, truncated, info = self.env.transition(
            as_layout_state(state), action)
        info = {name: value for name, value in info.items() if name not in _LAYOUT_ONLY_INFO}
        info["av2_crashed"] = info.pop("sender_crashed")
        info = jax.tree.map(lambda value: value[0], info)
        return obs[0], as_single_state(state), reward[0], terminated[0], truncated[0], info

    def step(self, key, state: EnvState, action, params: EnvParams):
        """One policy step with auto-reset. Returns (obs, state, reward, terminated, truncated,
        info); `info` adds `final_obs` and the finished episode's `episode_return`,
        `episode_sender_return` (AV 2's), `episode_length`, `episode_crashed`,
        `episode_merged` (valid where done)."""
        return self.auto_reset(self.transition(state, action), self.reset(key, params))

    @staticmethod
    def auto_reset(transition, reset):
        """`auto_reset` for one receiver: `step` is `auto_reset(transition(state, action),
        reset(key, params))`; an env that starts its episodes otherwise (e.g. with a chosen
        intent) passes its own reset."""
        terminated, truncated = transition[3], transition[4]
        return auto_reset(transition, reset, done=terminated | truncated, receivers=0)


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


def count_step(totals: dict, active, state: EnvState, reward, terminated, truncated,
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
