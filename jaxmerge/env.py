"""`IntentMerge`: the intent-merge scenario as a functional, jittable environment (gymnax-style).

    env = IntentMerge()
    params = env.default_params
    obs, state = env.reset(key, params)                     # training distribution
    obs, state = env.reset_case(key, case_index, params)    # a jittered start of CASES[i]
    obs, state = env.reset_to(scenario)                     # an explicit Scenario (host side)
    obs, state, reward, terminated, truncated, info = env.step(key, state, action, params)

`step` auto-resets: where the episode ends, the returned obs and state are a new episode's,
and `info` holds the finished episode's last observation and totals. `transition` is the same
step without the reset (deterministic; what the parity tests compare with highway-env).

Everything works on one environment and under `jax.vmap`; `params.sharing` switches the
paper's two scenarios without re-compiling. With `jax_enable_x64` on, it runs in float64.
Actions use highway-env's numbering (0 LANE_LEFT, 1 IDLE, 2 LANE_RIGHT, 3 FASTER, 4 SLOWER).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jaxmerge import control, dynamics, road, traffic
from jaxmerge import scenario as sc
from jaxmerge.observation import observe
from jaxmerge.reward import reward_terms, sender_reward_terms
from jaxmerge.state import EnvParams, EnvState, VehicleState

_TRIGGER_TABLE = np.array([list(sc.TRIGGERS[name]) or [sc.NO_TRIGGER] * 3
                           for name in sc.INTENTS])  # (4, 3) m
_COMMITTED = np.array([sc.COMMITTED_ACTION[name] for name in sc.INTENTS], dtype=np.int32)
_CASE_INTENT = np.array([sc.INTENT_ID[name] for name, _ in sc.CASES], dtype=np.int32)
_CASE_TRIGGER = np.array([sc.NO_TRIGGER if t is None else t for _, t in sc.CASES])
_NOMINAL = (sc.AV1_START, sc.AV2_START) + sc.HUMAN_STARTS
_NOMINAL_LANE = np.array([start[0] for start in _NOMINAL], dtype=np.int32)
_NOMINAL_S = np.array([start[1] for start in _NOMINAL])
_NOMINAL_SPEED = np.array([start[2] for start in _NOMINAL])
_HIGHWAY = np.isin(np.arange(sc.NUM_LANES), sc.HIGHWAY_LANE_IDS)
_RIGHT_LANE = np.isin(np.arange(sc.NUM_LANES), sc.RIGHT_HIGHWAY_LANE_IDS)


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


class IntentMerge:
    """The intent-aware merge scenario (see module docstring). Static: holds no state."""

    num_actions = len(sc.ACTIONS)
    obs_dim = sc.OBS_DIM

    @property
    def default_params(self) -> EnvParams:
        return EnvParams()

    # ------------------------------------------------------------------------------ resets
    def start(self, vehicles: VehicleState, intent, trigger_x, sharing):
        """(obs, state): an episode from placed vehicles (`initial_vehicles`), AV 2's intent
        index, trigger x (m; inf for IDLE) and whether it is shared (traceable)."""
        dtype = vehicles.speed.dtype
        state = EnvState(
            vehicles=vehicles, intent=jnp.asarray(intent, jnp.int32),
            trigger_x=jnp.asarray(trigger_x, dtype), sender_fired=jnp.asarray(False),
            sharing=jnp.asarray(sharing, bool), step_count=jnp.asarray(0, jnp.int32),
            merged=jnp.asarray(False), merge_step=jnp.asarray(-1, jnp.int32),
            episode_return=jnp.asarray(0.0, dtype), sender_return=jnp.asarray(0.0, dtype))
        return self.observe(state), state

    def _jittered_start(self, key, intent, trigger_x, params: EnvParams):
        s_key, v_key = jax.random.split(key)
        s = jnp.asarray(_NOMINAL_S, dtype=jnp.asarray(0.0).dtype)
        speed = jnp.asarray(_NOMINAL_SPEED, dtype=s.dtype)
        ds = jax.random.uniform(s_key, (sc.NUM_HUMANS,), s.dtype, -sc.HUMAN_S_JITTER,
                                sc.HUMAN_S_JITTER)
        dv = jax.random.uniform(v_key, (sc.NUM_HUMANS,), s.dtype, -sc.HUMAN_SPEED_JITTER,
                                sc.HUMAN_SPEED_JITTER)
        s = s.at[2:].add(jnp.where(params.jitter, ds, 0.0))
        speed = speed.at[2:].add(jnp.where(params.jitter, dv, 0.0))
        vehicles = initial_vehicles(_NOMINAL_LANE, s, speed)
        return self.start(vehicles, intent, trigger_x, params.sharing)

    def reset(self, key, params: EnvParams):
        """A start from the training distribution: intent uniform over the four (or over
        `params.intents`), trigger uniform over its three, humans jittered (unless
        `params.jitter` is off). Returns (obs, state)."""
        intent_key, trigger_key, start_key = jax.random.split(key, 3)
        # All four allowed (the paper's draw): exactly the draw there was before the mask.
        intent = jnp.where(
            jnp.all(params.intents), jax.random.randint(intent_key, (), 0, len(sc.INTENTS)),
            jax.random.categorical(intent_key, jnp.where(params.intents, 0.0, -jnp.inf)))
        trigger_index = jax.random.randint(trigger_key, (), 0, 3)
        trigger_x = jnp.asarray(_TRIGGER_TABLE)[intent, trigger_index]
        return self._jittered_start(start_key, intent, trigger_x, params)

    def reset_case(self, key, case_index, params: EnvParams):
        """A (jittered, unless `params.jitter` is off) start of `scenario.CASES[case_index]`."""
        case_index = jnp.asarray(case_index, jnp.int32)
        return self._jittered_start(key, jnp.asarray(_CASE_INTENT)[case_index],
                                    jnp.asarray(_CASE_TRIGGER)[case_index], params)

    def reset_to(self, scenario: sc.Scenario, params: EnvParams | None = None):
        """The start of an explicit `Scenario` (host side; its own `sharing` applies)."""
        if not isinstance(scenario, sc.Scenario):
            raise TypeError(f"reset_to needs a jaxmerge Scenario, got {type(scenario)}")
        del params  # the scenario fixes everything; kept for the gymnax-style signature
        vehicles = initial_vehicles(np.asarray(scenario.lanes), np.asarray(scenario.longitudinal),
                                    np.asarray(scenario.speeds))
        return self.start(vehicles, sc.INTENT_ID[scenario.intent], scenario.trigger_x,
                           scenario.sharing)

    # ------------------------------------------------------------------------------ step
    def observe(self, state: EnvState):
        """(29,) float32 observation (`jaxmerge.observation`)."""
        v = state.vehicles
        return observe(jnp, v.position, v.heading, v.speed, state.observed_intent)

    def sender_action(self, state: EnvState):
        """AV 2's action this policy step: the committed one at the first step with x >= trigger."""
        fire = ~state.sender_fired & (state.vehicles.position[1, 0] >= state.trigger_x)
        action = jnp.where(fire, jnp.asarray(_COMMITTED)[state.intent], sc.ACTION_ID["IDLE"])
        return action, fire

    def transition(self, state: EnvState, action):
        """One policy step without auto-reset: (obs, state, reward, terminated, truncated, info).

        `reward` is AV 1's; `info["sender_reward"]` is AV 2's (`reward.sender_reward_terms`),
        `info["sender_rewards"]` its terms, and `state.sender_return` their running sum."""
        action = jnp.asarray(action, jnp.int32)
        sender, fire = self.sender_action(state)
        vehicles = dynamics.policy_step(state.vehicles, jnp.stack([action, sender]))
        step_count = state.step_count + 1

        av1_lane = vehicles.lane[0]
        merged_now = ~state.merged & jnp.asarray(_HIGHWAY)[av1_lane]
        front, rear, gaps = self._merge_neighbours(vehicles)
        terms = reward_terms(
            jnp, speed=vehicles.speed[0], on_right_lane=jnp.asarray(_RIGHT_LANE)[av1_lane],
            crashed=vehicles.crashed[0], merged_now=merged_now, merge_step=step_count,
            has_front=front, front_gap=gaps["front_gap"], has_rear=rear,
            rear_gap=gaps["rear_gap"], rear_speed=gaps["rear_speed"])
        reward = sum(terms.values())
        # AV 2's (the sender's) reward, from its own speed and crash at the end of the step.
        sender_terms = sender_reward_terms(jnp, speed=vehicles.speed[1],
                                           crashed=vehicles.crashed[1])
        sender_reward = sum(sender_terms.values())
        terminated = vehicles.crashed[0] | (vehicles.position[0, 0] > sc.TERMINAL_X)
        truncated = (step_count >= sc.MAX_EPISODE_STEPS) & ~terminated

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
            "merged_now": merged_now,
            "merged": state.merged,
            "merge_step": state.merge_step,
            "front_gap": jnp.where(merged_now & front, gaps["front_gap"], nan),
            "rear_gap": jnp.where(merged_now & rear, gaps["rear_gap"], nan),
            "front_speed": jnp.where(merged_now & front, gaps["front_speed"], nan),
            "rear_speed": jnp.where(merged_now & rear, gaps["rear_speed"], nan),
            "speed_at_merge": jnp.where(merged_now, vehicles.speed[0], nan),
            "crashed": vehicles.crashed[0],
            "av2_crashed": vehicles.crashed[1],
        }
        return self.observe(state), state, reward, terminated, truncated, info

    def _merge_neighbours(self, vehicles: VehicleState):
        """AV 1's front and rear neighbours on its lane, and the gaps to them (m)."""
        v = vehicles
        objects = traffic.make_objects(v.position, *dynamics.heading_trigonometry(v.heading),
                                       v.speed, v.target_speed, v.lane)
        front, rear = traffic.neighbours(objects, [0], v.lane[:1])
        me = objects[0]
        x0 = me.lane_x0
        gaps = {
            "front_gap": (front.object.x[0] - x0) - (me.x - x0),
            "rear_gap": -((rear.object.x[0] - x0) - (me.x - x0)),
            "front_speed": front.object.speed[0],
            "rear_speed": rear.object.speed[0],
        }
        return front.exists[0], rear.exists[0], gaps

    def step(self, key, state: EnvState, action, params: EnvParams):
        """One policy step with auto-reset. Returns (obs, state, reward, terminated, truncated,
        info); `info` adds `final_obs` and the finished episode's `episode_return`,
        `episode_sender_return` (AV 2's), `episode_length`, `episode_crashed`,
        `episode_merged` (valid where done)."""
        return self.auto_reset(self.transition(state, action), self.reset(key, params))

    @staticmethod
    def auto_reset(transition, reset):
        """gymnax's auto-reset: `transition`'s outputs where the episode goes on, `reset`'s
        (obs, state) where it ended; `info` gains the finished episode's last observation and
        totals. `step` is `auto_reset(transition(state, action), reset(key, params))`; an env
        that starts its episodes otherwise (e.g. with a chosen intent) passes its own reset."""
        obs, next_state, reward, terminated, truncated, info = transition
        reset_obs, reset_state = reset
        done = terminated | truncated
        info = dict(info, final_obs=obs, done=done,
                    episode_return=next_state.episode_return,
                    episode_sender_return=next_state.sender_return,
                    episode_length=next_state.step_count,
                    episode_crashed=next_state.vehicles.crashed[0],
                    episode_merged=next_state.merged)
        state = jax.tree.map(lambda a, b: jnp.where(done, a, b), reset_state, next_state)
        obs = jnp.where(done, reset_obs, obs)
        return obs, state, reward, terminated, truncated, info
