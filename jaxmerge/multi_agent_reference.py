"""A `Layout` on highway-env with its multi-agent types: the reference of `MultiAgentMerge`.

`MultiAgentMergeEnv` subclasses highway-env's `MergeEnv` as `jaxmerge.reference` does (same
road, 30 m/s speed limits, neighbours on connected lanes) and builds the layout's vehicles in
slot order: the receivers (`MDPVehicle`s made by the action type's `vehicle_class`, appended
to `controlled_vehicles`), the senders (`MDPVehicle`s driven by their intent rule) and the
humans (`IDMVehicle`). The receivers act through highway-env's `MultiAgentAction` (one
`DiscreteMetaAction` per receiver: `step` takes a tuple of K actions) and observe through its
`MultiAgentObservation` of `KinematicObservation`s (`multi_agent.OBSERVATION_CONFIG`), with the
senders' intents appended as columns (`SharedIntentObservation`).

`step` returns the mean of the receivers' rewards (as highway-env's multi-agent envs do) and
puts the per-agent values in ``info["agents_rewards"]`` and ``info["agents_terminated"]``
(`highway_env.envs.common.abstract.MultiAgentWrapper` turns those into the step's reward and
terminated), the senders' in ``info["sender_rewards"]``. Termination: any receiver crashed or
all past x = 370 m (`IntersectionEnv._is_terminated`); truncation after 20 policy steps.

Registered as ``jaxmerge/MultiAgentMerge-highway-v0`` on ``import jaxmerge`` (keyword
``layout``: a `Layout` or a name in `layout.LAYOUTS`).
"""

from __future__ import annotations

import math

import numpy as np
from gymnasium import spaces
from highway_env.envs.common.observation import MultiAgentObservation
from highway_env.envs.merge_env import MergeEnv
from highway_env.vehicle.behavior import IDMVehicle
from highway_env.vehicle.controller import MDPVehicle
from highway_env.vehicle.graphics import VehicleGraphics

from jaxmerge import scenario as sc
from jaxmerge.layout import LAYOUTS, Episode, Layout
from jaxmerge.reward import reward_terms, sender_reward_terms

# Kept equal to `multi_agent`'s (that module imports JAX; this one must not).
OBSERVATION_CONFIG = {
    "type": "Kinematics", "features": ["presence", "x", "y", "vx", "vy"],
    "features_range": {"x": [-200.0, 200.0], "y": [-12.0, 12.0], "vx": [-80.0, 80.0],
                       "vy": [-80.0, 80.0]},
    "absolute": False, "normalize": True, "clip": False, "see_behind": True,
    "order": "sorted", "include_obstacles": True,
}
INTENT_COLUMNS = len(sc.INTENT_VECTOR_ORDER)


class SharedIntentObservation(MultiAgentObservation):
    """highway-env's `MultiAgentObservation` of Kinematics, each row followed by the intent
    columns: the row's vehicle's intent vector when it is a sender and sharing is on, zeros
    otherwise (the ego's row, humans, the obstacle, empty rows)."""

    def space(self) -> spaces.Tuple:
        return spaces.Tuple([spaces.Box(-np.inf, np.inf, shape=(
            obs_type.vehicles_count, len(obs_type.features) + INTENT_COLUMNS),
            dtype=np.float32) for obs_type in self.agents_observation_types])

    def observe(self) -> tuple:
        env: MultiAgentMergeEnv = self.env
        vectors = env.shared_intents()
        out = []
        for obs_type in self.agents_observation_types:
            kinematic = obs_type.observe()
            ego = obs_type.observer_vehicle
            # The rows' objects, as `KinematicObservation.observe` lists them.
            close = env.road.close_objects_to(
                ego, env.PERCEPTION_DISTANCE, count=obs_type.vehicles_count - 1,
                see_behind=obs_type.see_behind, sort=obs_type.order == "sorted",
                vehicles_only=not obs_type.include_obstacles)
            extra = np.zeros((obs_type.vehicles_count, INTENT_COLUMNS))
            for row, other in enumerate(close[-obs_type.vehicles_count + 1:], start=1):
                extra[row] = vectors.get(id(other), 0.0)
            out.append(np.concatenate([kinematic, extra.astype(np.float32)], axis=1))
        return tuple(out)


class MultiAgentMergeEnv(MergeEnv):
    """A layout's episodes on highway-env (module docstring).

    Args:
        layout: a `Layout`, or the name of one in `LAYOUTS`.
        episode: the `layout.Episode` run at every reset; None draws one per reset from the
            env's seeded `np_random` (`Layout.sample`).
        sharing: whether drawn episodes share the intents (ignored when `episode` is given).
        config: highway-env config overrides.

    A reset may also take ``options={"episode": Episode}`` for that episode only.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 2}

    def __init__(self, layout: Layout | str = "two_by_two", episode: Episode | None = None,
                 sharing: bool = True, config: dict | None = None,
                 render_mode: str | None = None) -> None:
        if isinstance(layout, str):
            if layout not in LAYOUTS:
                raise ValueError(f"unknown layout {layout!r}; shipped: {', '.join(LAYOUTS)}")
            layout = LAYOUTS[layout]
        if not isinstance(layout, Layout):
            raise TypeError(f"layout must be a jaxmerge Layout or a name, got {type(layout)}")
        self.layout = layout
        self._fixed_episode = episode
        self._sharing = bool(sharing)
        self.episode = episode or layout.nominal(sharing=self._sharing)
        self._episode_option = None
        super().__init__(config=config, render_mode=render_mode)

    @classmethod
    def default_config(cls) -> dict:
        config = super().default_config()
        config.update({
            "action": {"type": "MultiAgentAction", "action_config": {
                "type": "DiscreteMetaAction", "target_speeds": list(sc.AV1_TARGET_SPEEDS)}},
            "observation": {"type": "MultiAgentObservation",
                            "observation_config": dict(OBSERVATION_CONFIG)},
            "simulation_frequency": sc.SIMULATION_FREQUENCY,
            "policy_frequency": sc.POLICY_FREQUENCY,
            "neighbour_vehicles_connected_lanes": True,
        })
        return config

    def define_spaces(self) -> None:
        self.config["action"]["action_config"]["target_speeds"] = list(
            self.layout.receiver_target_speeds)
        self.config["observation"]["observation_config"]["vehicles_count"] = (
            self.layout.observed_vehicles)
        super().define_spaces()
        self.observation_type = SharedIntentObservation(
            self, self.config["observation"]["observation_config"])
        self.observation_space = self.observation_type.space()

    # ---------------------------------------------------------------------------- reset
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        options = dict(options or {})
        self._episode_option = options.pop("episode", None)
        if self._episode_option is not None and not isinstance(self._episode_option, Episode):
            raise TypeError("options['episode'] must be a jaxmerge.layout Episode")
        return super().reset(seed=seed, options=options or None)

    def _reset(self) -> None:
        if self._episode_option is not None:
            self.episode = self._episode_option
        elif self._fixed_episode is not None:
            self.episode = self._fixed_episode
        else:
            self.episode = self.layout.sample(self.np_random, sharing=self._sharing)
        self.policy_steps = 0
        k, m = self.layout.num_receivers, self.layout.num_senders
        self.sender_fired = [False] * m
        self.merged = [False] * k
        self.merge_step = [-1] * k
        self._make_road()
        self._make_vehicles()

    def _make_road(self) -> None:
        super()._make_road()
        for lane in self.road.network.lanes_list():
            lane.speed_limit = sc.SPEED_LIMIT

    def _make_vehicles(self) -> None:
        road, episode, layout = self.road, self.episode, self.layout
        vehicles = []
        k, c = layout.num_receivers, layout.num_controlled
        for slot, (lane, s, speed) in enumerate(
                zip(episode.lanes, episode.longitudinal, episode.speeds, strict=True)):
            position = road.network.get_lane(sc.LANE_INDICES[lane]).position(s, 0.0)
            if slot < k:
                vehicle = self.action_type.vehicle_class(road, position, speed=speed)
            elif slot < c:
                vehicle = MDPVehicle(road, position, speed=speed,
                                     target_speeds=layout.sender_target_speeds)
                vehicle.color = VehicleGraphics.YELLOW
            else:
                vehicle = IDMVehicle(road, position, speed=speed)
            vehicles.append(vehicle)
        road.vehicles = vehicles
        self.controlled_vehicles = vehicles[:k]

    # ---------------------------------------------------------------------------- step
    @property
    def senders(self) -> list[MDPVehicle]:
        return self.road.vehicles[self.layout.num_receivers:self.layout.num_controlled]

    def shared_intents(self) -> dict[int, np.ndarray]:
        """id(sender vehicle) -> its intent vector, when sharing is on (else empty)."""
        if not self.episode.sharing:
            return {}
        return {id(vehicle): np.array(sc.INTENT_VECTORS[name])
                for vehicle, name in zip(self.senders, self.episode.intents, strict=True)}

    def sender_actions(self) -> list[int]:
        """Each sender's action for the coming policy step, by the paper's rule."""
        actions = []
        for i, (vehicle, intent, trigger) in enumerate(zip(
                self.senders, self.episode.intents, self.episode.trigger_x, strict=True)):
            fire = not self.sender_fired[i] and vehicle.position[0] >= trigger
            actions.append(sc.COMMITTED_ACTION[intent] if fire else sc.ACTION_ID["IDLE"])
        return actions

    def step(self, action):
        action = tuple(int(a) for a in np.asarray(action).reshape(-1))
        if len(action) != self.layout.num_receivers or not all(
                0 <= a < len(sc.ACTIONS) for a in action):
            raise ValueError(f"give {self.layout.num_receivers} meta-actions in 0..4, got "
                             f"{action!r}")
        sender_actions = self.sender_actions()
        for i, (vehicle, a) in enumerate(zip(self.senders, sender_actions, strict=True)):
            if a != sc.ACTION_ID["IDLE"]:
                vehicle.act(sc.ACTIONS[a])
                self.sender_fired[i] = True
        self.time += 1 / self.config["policy_frequency"]
        self._simulate(action)
        self.policy_steps += 1
        terms = [self._agent_reward_terms(k) for k in range(self.layout.num_receivers)]
        agents_rewards = tuple(float(sum(t.values())) for t in terms)
        sender_terms = [{name: float(v) for name, v in sender_reward_terms(
            np, speed=float(vehicle.speed), crashed=bool(vehicle.crashed)).items()}
            for vehicle in self.senders]
        terminated = self._is_terminated()
        truncated = self._is_truncated() and not terminated
        obs = self.observation_type.observe()
        info = {
            "action": action,
            "sender_actions": tuple(sender_actions),
            "policy_step": self.policy_steps,
            "agents_rewards": agents_rewards,
            "agents_terminated": tuple(self._agent_is_terminal(v)
                                       for v in self.controlled_vehicles),
            "rewards": terms,
            "sender_rewards": tuple(float(sum(t.values())) for t in sender_terms),
            "sender_reward_terms": sender_terms,
            "merged": tuple(self.merged),
            "merge_step": tuple(self.merge_step),
            "crashed": tuple(bool(v.crashed) for v in self.controlled_vehicles),
            "sender_crashed": tuple(bool(v.crashed) for v in self.senders),
            "avail_actions": self.avail_actions(),
        }
        return obs, float(np.mean(agents_rewards)), terminated, truncated, info

    def avail_actions(self) -> tuple[tuple[int, ...], ...]:
        """Per receiver, `DiscreteMetaAction.get_available_actions` (sorted action ids)."""
        return tuple(tuple(sorted(t.get_available_actions()))
                     for t in self.action_type.agents_action_types)

    def _agent_reward_terms(self, k: int) -> dict[str, float]:
        vehicle = self.controlled_vehicles[k]
        lane_id = sc.LANE_ID[vehicle.lane_index]
        merged_now = (not self.merged[k]) and lane_id in sc.HIGHWAY_LANE_IDS
        has_front = has_rear = False
        front_gap = rear_gap = rear_speed = math.nan
        if merged_now:
            self.merged[k] = True
            self.merge_step[k] = self.policy_steps
            front, rear = self.road.neighbour_vehicles(vehicle, vehicle.lane_index)
            if front is not None:
                has_front, front_gap = True, float(vehicle.lane_distance_to(front))
            if rear is not None:
                has_rear = True
                rear_gap, rear_speed = float(-vehicle.lane_distance_to(rear)), float(rear.speed)
        terms = reward_terms(
            np, speed=float(vehicle.speed), on_right_lane=lane_id in sc.RIGHT_HIGHWAY_LANE_IDS,
            crashed=bool(vehicle.crashed), merged_now=merged_now, merge_step=self.policy_steps,
            has_front=has_front, front_gap=front_gap, has_rear=has_rear, rear_gap=rear_gap,
            rear_speed=rear_speed)
        return {name: float(value) for name, value in terms.items()}

    def _agent_is_terminal(self, vehicle) -> bool:
        return bool(vehicle.crashed or vehicle.position[0] > sc.TERMINAL_X)

    def _is_terminated(self) -> bool:
        return bool(any(v.crashed for v in self.controlled_vehicles)
                    or all(v.position[0] > sc.TERMINAL_X for v in self.controlled_vehicles))

    def _is_truncated(self) -> bool:
        return self.policy_steps >= sc.MAX_EPISODE_STEPS

    def _info(self, obs, action=None) -> dict:
        """The reset's info (`step` builds its own)."""
        return {"intents": self.episode.intents, "triggers": self.episode.triggers,
                "sharing": self.episode.sharing, "policy_step": 0,
                "avail_actions": self.avail_actions()}
