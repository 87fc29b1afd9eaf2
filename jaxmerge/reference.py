"""A `Layout` on highway-env: the reference simulator, for the paper's scenario and every layout.

`MergeReference` subclasses highway-env's `MergeEnv` and keeps its road, its classes and its
update loop; it changes only what the paper, docs/scenario.md and docs/layouts.md say:

- the layout's vehicles, in `road.vehicles` slot order: the receivers (`MDPVehicle`s made by
  the action type's `vehicle_class`, the `controlled_vehicles`), the senders (`MDPVehicle`s
  driven by their intent rule) and the humans (`IDMVehicle`), placed by a `layout.Episode`;
- every lane's speed limit is 30 m/s, and neighbours are searched on connected lanes;
- the rewards (`jaxmerge.reward`: each receiver's and each sender's), shared with the JAX
  simulator; a receiver is terminal when it has crashed or passed x = 370 m, the episode
  terminated when any receiver has crashed or all are past 370 m
  (`IntersectionEnv._is_terminated`), truncated after 20 policy steps.

Two faces of it, as the JAX simulator has (`jaxmerge.env`):

- `IntentMergeEnv`, the paper's scenario (`layout.PAPER_SINGLE`): one receiver, AV 1, acting
  through `DiscreteMetaAction` and observing `jaxmerge.observation.observe`; episodes are
  `Scenario`s. Registered as ``jaxmerge/IntentMerge-highway-v0``.
- `MultiAgentMergeEnv`, any layout: the receivers act through highway-env's
  `MultiAgentAction` (`step` takes a tuple of K actions) and observe through its
  `MultiAgentObservation` of `KinematicObservation`s (`observation.OBSERVATION_CONFIG`) with
  the senders' intents as columns (`SharedIntentObservation`). `step` returns the mean of the
  receivers' rewards (as highway-env's multi-agent envs do) with the per-agent values in
  ``info["agents_rewards"]`` and ``info["agents_terminated"]``
  (`highway_env.envs.common.abstract.MultiAgentWrapper` turns those into the step's reward
  and terminated). Registered as ``jaxmerge/MultiAgentMerge-highway-v0`` (keyword
  ``layout``: a `Layout` or a name in `layout.LAYOUTS`).

This module imports no JAX.
"""

from __future__ import annotations

import math

import numpy as np
from gymnasium import spaces
from highway_env.envs.common.observation import MultiAgentObservation, ObservationType
from highway_env.envs.merge_env import MergeEnv
from highway_env.vehicle.behavior import IDMVehicle
from highway_env.vehicle.controller import MDPVehicle
from highway_env.vehicle.graphics import VehicleGraphics

from jaxmerge import scenario as sc
from jaxmerge.layout import PAPER_SINGLE, Episode, Layout, layout_named
from jaxmerge.observation import INTENT_COLUMNS, OBSERVATION_CONFIG, observe
from jaxmerge.reward import reward_terms, sender_reward_terms

# The merge's figures a receiver's step gives (`MergeReference.receiver_terms`): gaps (m) to its
# front and rear neighbours, their speeds and its own (m/s), at the merge step; None at other
# steps or without that neighbour.
MERGE_INFO_KEYS = ("front_gap", "rear_gap", "front_speed", "rear_speed", "speed_at_merge")


class MergeReference(MergeEnv):
    """A layout's episodes on highway-env (module docstring); subclasses choose the action and
    observation types and what `step` returns.

    Args:
        layout: the `Layout`.
        episode: the `layout.Episode` run at every reset; None draws one per reset from the
            env's seeded `np_random` (`Layout.sample`).
        sharing: whether drawn episodes share the intents (ignored when `episode` is given).
        config: highway-env config overrides.
        render_mode: None or "rgb_array" (past trajectories are drawn when rendering).

    A reset may also take ``options={"episode": Episode}`` for that episode only.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 2}

    def __init__(self, layout: Layout, episode: Episode | None = None, sharing: bool = True,
                 config: dict | None = None, render_mode: str | None = None) -> None:
        if not isinstance(layout, Layout):
            raise TypeError(f"layout must be a jaxmerge Layout, got {type(layout)}")
        if episode is not None and not isinstance(episode, Episode):
            raise TypeError(f"episode must be a jaxmerge.layout Episode or None, got "
                            f"{type(episode)}")
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.layout = layout
        self._fixed_episode = episode
        self._sharing = bool(sharing)
        self.episode = episode or layout.nominal(sharing=self._sharing)
        self._episode_option = None
        config = dict(config or {})
        config.setdefault("show_trajectories", render_mode is not None)
        super().__init__(config=config, render_mode=render_mode)

    @classmethod
    def default_config(cls) -> dict:
        config = super().default_config()
        config.update({
            "simulation_frequency": sc.SIMULATION_FREQUENCY,
            "policy_frequency": sc.POLICY_FREQUENCY,
            "neighbour_vehicles_connected_lanes": True,
            "screen_width": 1200,
            "screen_height": 200,
            "centering_position": [0.5, 0.5],
            "scaling": 2.6,
        })
        return config

    # ---------------------------------------------------------------------------- reset
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        options = dict(options or {})
        self._episode_option = options.pop("episode", None)
        if self._episode_option is not None and not isinstance(self._episode_option, Episode):
            raise TypeError("options['episode'] must be a jaxmerge.layout Episode")
        # gymnasium seeds self.np_random inside super().reset; the episode is drawn after it,
        # in _reset, so that a seed fixes the episode.
        return super().reset(seed=seed, options=options or None)

    def _reset(self) -> None:
        if self._episode_option is not None:
            self.episode = self._episode_option
        elif self._fixed_episode is not None:
            self.episode = self._fixed_episode
        else:
            self.episode = self.layout.sample(self.np_random, sharing=self._sharing)
        self.policy_steps = 0
        self.sender_fired = [False] * self.layout.num_senders
        self.merged = [False] * self.layout.num_receivers
        self.merge_step = [-1] * self.layout.num_receivers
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

    def sender_actions(self) -> list[int]:
        """Each sender's action for the coming policy step (highway-env numbering), by the
        paper's rule: IDLE until the first policy step at which its x >= its trigger, then the
        committed action once, then IDLE."""
        actions = []
        for i, (vehicle, intent, trigger) in enumerate(zip(
                self.senders, self.episode.intents, self.episode.trigger_x, strict=True)):
            fire = not self.sender_fired[i] and vehicle.position[0] >= trigger
            actions.append(sc.COMMITTED_ACTION[intent] if fire else sc.ACTION_ID["IDLE"])
        return actions

    def advance(self, action) -> list[int]:
        """One policy step of the road: the senders act (on the first sub-step, before the
        receivers' `action`, as `action_type.act` is applied; the order does not matter, each
        changes only itself), then highway-env's `_simulate`. Returns the senders' actions."""
        sender_actions = self.sender_actions()
        for i, (vehicle, a) in enumerate(zip(self.senders, sender_actions, strict=True)):
            if a != sc.ACTION_ID["IDLE"]:
                vehicle.act(sc.ACTIONS[a])
                self.sender_fired[i] = True
        self.time += 1 / self.config["policy_frequency"]
        self._simulate(action)
        self.policy_steps += 1
        return sender_actions

    def receiver_terms(self, k: int) -> tuple[dict[str, float], dict[str, float | None]]:
        """Receiver k's reward terms at the end of the policy step, and its merge's figures
        (`MERGE_INFO_KEYS`); marks its merge."""
        vehicle = self.controlled_vehicles[k]
        lane_id = sc.LANE_ID[vehicle.lane_index]
        merged_now = (not self.merged[k]) and lane_id in sc.HIGHWAY_LANE_IDS
        # None where there is no value (not the merge step, or no such neighbour): NaN would
        # make two equal infos compare unequal (nan != nan), which `check_env` rejects.
        merge_info: dict[str, float | None] = dict.fromkeys(MERGE_INFO_KEYS)
        has_front = has_rear = False
        if merged_now:
            self.merged[k] = True
            self.merge_step[k] = self.policy_steps
            front, rear = self.road.neighbour_vehicles(vehicle, vehicle.lane_index)
            merge_info["speed_at_merge"] = float(vehicle.speed)
            if front is not None:
                has_front = True
                merge_info["front_gap"] = float(vehicle.lane_distance_to(front))
                merge_info["front_speed"] = float(front.speed)
            if rear is not None:
                has_rear = True
                merge_info["rear_gap"] = float(-vehicle.lane_distance_to(rear))
                merge_info["rear_speed"] = float(rear.speed)
        # `reward_terms` ignores the value of an absent neighbour's gap: any number does.
        given = {name: math.nan if value is None else value for name, value in merge_info.items()}
        terms = reward_terms(
            np, speed=float(vehicle.speed), on_right_lane=lane_id in sc.RIGHT_HIGHWAY_LANE_IDS,
            crashed=bool(vehicle.crashed), merged_now=merged_now, merge_step=self.policy_steps,
            has_front=has_front, front_gap=given["front_gap"], has_rear=has_rear,
            rear_gap=given["rear_gap"], rear_speed=given["rear_speed"])
        return {name: float(value) for name, value in terms.items()}, merge_info

    def sender_terms(self) -> list[dict[str, float]]:
        """Each sender's reward terms at the end of the policy step."""
        return [{name: float(v) for name, v in sender_reward_terms(
            np, speed=float(vehicle.speed), crashed=bool(vehicle.crashed)).items()}
            for vehicle in self.senders]

    def _agent_is_terminal(self, vehicle) -> bool:
        return bool(vehicle.crashed or vehicle.position[0] > sc.TERMINAL_X)

    def _is_terminated(self) -> bool:
        return bool(any(v.crashed for v in self.controlled_vehicles)
                    or all(v.position[0] > sc.TERMINAL_X for v in self.controlled_vehicles))

    def _is_truncated(self) -> bool:
        return self.policy_steps >= sc.MAX_EPISODE_STEPS


# --------------------------------------------------------------------------------------------
# The paper's scenario: one receiver, the paper's observation.
# --------------------------------------------------------------------------------------------
class IntentObservation(ObservationType):
    """highway-env observation type computing `jaxmerge.observation.observe` on the road."""

    def __init__(self, env: IntentMergeEnv, **kwargs) -> None:
        super().__init__(env)

    def space(self) -> spaces.Space:
        return spaces.Box(-np.inf, np.inf, shape=self.env.layout.obs_shape, dtype=np.float32)

    def observe(self) -> np.ndarray:
        env: IntentMergeEnv = self.env
        vehicles = env.road.vehicles
        position = np.array([v.position for v in vehicles])
        heading = np.array([v.heading for v in vehicles])
        speed = np.array([v.speed for v in vehicles])
        return observe(np, position, heading, speed, np.array(env.scenario.observed_intent))


class IntentMergeEnv(MergeReference):
    """highway-env's merge road with the paper's intent-sharing scenario.

    Args:
        scenario: the `Scenario` run at every reset; None samples one from the training
            distribution at each reset, from the env's seeded `np_random`.
        sharing: whether sampled scenarios share the intent (ignored when `scenario` is given).
        config: highway-env config overrides.
        render_mode: None or "rgb_array" (past trajectories are drawn when rendering).

    A reset may also take ``options={"scenario": Scenario}`` for that episode only.
    """

    def __init__(self, scenario: sc.Scenario | None = None, sharing: bool = True,
                 config: dict | None = None, render_mode: str | None = None) -> None:
        if scenario is not None and not isinstance(scenario, sc.Scenario):
            raise TypeError(f"scenario must be a jaxmerge Scenario or None, got {type(scenario)}")
        super().__init__(PAPER_SINGLE, None if scenario is None else _episode_of(scenario),
                         sharing, config, render_mode)

    @classmethod
    def default_config(cls) -> dict:
        config = super().default_config()
        config["action"] = {"type": "DiscreteMetaAction",
                            "target_speeds": list(sc.AV1_TARGET_SPEEDS)}
        return config

    @property
    def scenario(self) -> sc.Scenario:
        """The episode's `Scenario`."""
        return self.episode.scenario()

    def define_spaces(self) -> None:
        super().define_spaces()
        self.observation_type = IntentObservation(self)
        self.observation_space = self.observation_type.space()

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        options = dict(options or {})
        scenario = options.pop("scenario", None)
        if scenario is not None:
            if not isinstance(scenario, sc.Scenario):
                raise TypeError("options['scenario'] must be a jaxmerge Scenario")
            options["episode"] = _episode_of(scenario)
        return super().reset(seed=seed, options=options or None)

    @property
    def sender(self) -> MDPVehicle:
        """AV 2, the intent sender."""
        return self.senders[0]

    def sender_action(self) -> int:
        """AV 2's action for the coming policy step (`sender_actions`)."""
        return self.sender_actions()[0]

    def step(self, action):
        # `Discrete.contains` takes Python ints, numpy integer scalars and 0-d integer arrays;
        # a bool passes it as 0 / 1, so it is refused here explicitly (as are floats, strings).
        if isinstance(action, bool | np.bool_) or not self.action_space.contains(action):
            names = ", ".join(f"{i} {name}" for i, name in enumerate(sc.ACTIONS))
            raise ValueError(f"action {action!r} is not a meta-action: give an integer in "
                             f"0..{len(sc.ACTIONS) - 1} ({names})")
        sender_action = self.advance(action)[0]
        terms, merge_info = self.receiver_terms(0)
        reward = float(sum(terms.values()))
        sender_terms = self.sender_terms()[0]
        terminated = self._is_terminated()
        truncated = self._is_truncated() and not terminated
        obs = self.observation_type.observe()
        scenario = self.scenario
        info = {
            "action": int(action),
            "sender_action": int(sender_action),
            "policy_step": self.policy_steps,
            "rewards": terms,
            "sender_reward": float(sum(sender_terms.values())),  # AV 2's (the sender's)
            "sender_rewards": sender_terms,
            "merged": self.merged[0],
            "merge_step": self.merge_step[0],
            **merge_info,
            "av1_crashed": bool(self.vehicle.crashed),
            "av2_crashed": bool(self.sender.crashed),
            "speed": float(self.vehicle.speed),
            "crashed": bool(self.vehicle.crashed),
            "intent": scenario.intent,
            "trigger": scenario.trigger,
        }
        return obs, reward, terminated, truncated, info

    def _info(self, obs, action=None) -> dict:
        """The reset's info (`step` builds its own)."""
        scenario = self.scenario
        return {"intent": scenario.intent, "trigger": scenario.trigger,
                "sharing": scenario.sharing, "policy_step": 0, "merged": False,
                "merge_step": -1, "av1_crashed": False, "av2_crashed": False}


def _episode_of(scenario: sc.Scenario) -> Episode:
    return Episode(intents=(scenario.intent,), triggers=(scenario.trigger,),
                   sharing=scenario.sharing, lanes=scenario.lanes,
                   longitudinal=scenario.longitudinal, speeds=scenario.speeds)


# --------------------------------------------------------------------------------------------
# Any layout: highway-env's multi-agent types.
# --------------------------------------------------------------------------------------------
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


class MultiAgentMergeEnv(MergeReference):
    """A layout's episodes with highway-env's multi-agent types (module docstring); `layout`
    is a `Layout` or the name of one in `LAYOUTS`, and must have the "kinematics"
    observation."""

    def __init__(self, layout: Layout | str = "two_by_two", episode: Episode | None = None,
                 sharing: bool = True, config: dict | None = None,
                 render_mode: str | None = None) -> None:
        layout = layout_named(layout)
        if layout.observation != "kinematics":
            raise ValueError(f"layout {layout.name!r}: MultiAgentMergeEnv observes Kinematics; "
                             f"its observation is {layout.observation!r} (IntentMergeEnv "
                             "serves the paper's)")
        super().__init__(layout, episode, sharing, config, render_mode)

    @classmethod
    def default_config(cls) -> dict:
        config = super().default_config()
        config.update({
            "action": {"type": "MultiAgentAction", "action_config": {
                "type": "DiscreteMetaAction", "target_speeds": list(sc.AV1_TARGET_SPEEDS)}},
            "observation": {"type": "MultiAgentObservation",
                            "observation_config": dict(OBSERVATION_CONFIG)},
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

    def shared_intents(self) -> dict[int, np.ndarray]:
        """id(sender vehicle) -> its intent vector, when sharing is on (else empty)."""
        if not self.episode.sharing:
            return {}
        return {id(vehicle): np.array(sc.INTENT_VECTORS[name])
                for vehicle, name in zip(self.senders, self.episode.intents, strict=True)}

    def step(self, action):
        action = tuple(int(a) for a in np.asarray(action).reshape(-1))
        if len(action) != self.layout.num_receivers or not all(
                0 <= a < len(sc.ACTIONS) for a in action):
            raise ValueError(f"give {self.layout.num_receivers} meta-actions in 0..4, got "
                             f"{action!r}")
        sender_actions = self.advance(action)
        terms = [self.receiver_terms(k)[0] for k in range(self.layout.num_receivers)]
        agents_rewards = tuple(float(sum(t.values())) for t in terms)
        sender_terms = self.sender_terms()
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

    def _info(self, obs, action=None) -> dict:
        """The reset's info (`step` builds its own)."""
        return {"intents": self.episode.intents, "triggers": self.episode.triggers,
                "sharing": self.episode.sharing, "policy_step": 0,
                "avail_actions": self.avail_actions()}
