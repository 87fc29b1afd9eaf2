"""The paper's scenario on highway-env: the reference simulator.

`IntentMergeEnv` subclasses highway-env's `MergeEnv` and keeps its road, its classes and its
update loop; it changes only what the paper and docs/scenario.md say:

- the vehicles, in `road.vehicles` slot order: AV 1 (`MDPVehicle`, the action), AV 2
  (`MDPVehicle` driven by its intent rule), four `IDMVehicle` humans, placed by a `Scenario`;
- every lane's speed limit is 30 m/s, and neighbours are searched on connected lanes;
- the observation (`jaxmerge.observation`) and the rewards (`jaxmerge.reward`: AV 1's, the
  step's reward, and AV 2's, ``info["sender_reward"]``), shared with the JAX simulator;
  termination on a crash of AV 1 or x > 370 m, truncation after 20 policy steps.

Registered as ``jaxmerge/IntentMerge-highway-v0`` on ``import jaxmerge``.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from gymnasium import spaces
from highway_env.envs.common.observation import ObservationType
from highway_env.envs.merge_env import MergeEnv
from highway_env.vehicle.behavior import IDMVehicle
from highway_env.vehicle.controller import MDPVehicle
from highway_env.vehicle.graphics import VehicleGraphics

from jaxmerge import scenario as sc
from jaxmerge.observation import observe
from jaxmerge.reward import reward_terms, sender_reward_terms

SENDER_SLOT = 1
# The merge's figures in `step`'s info: gaps (m) to AV 1's front and rear neighbours, their
# speeds and AV 1's (m/s), at the merge step; None at other steps or without that neighbour.
MERGE_INFO_KEYS = ("front_gap", "rear_gap", "front_speed", "rear_speed", "speed_at_merge")


class IntentObservation(ObservationType):
    """highway-env observation type computing `jaxmerge.observation.observe` on the road."""

    def __init__(self, env: IntentMergeEnv, **kwargs) -> None:
        super().__init__(env)

    def space(self) -> spaces.Space:
        return spaces.Box(-np.inf, np.inf, shape=(sc.OBS_DIM,), dtype=np.float32)

    def observe(self) -> np.ndarray:
        env: IntentMergeEnv = self.env
        vehicles = env.road.vehicles
        position = np.array([v.position for v in vehicles])
        heading = np.array([v.heading for v in vehicles])
        speed = np.array([v.speed for v in vehicles])
        return observe(np, position, heading, speed, np.array(env.scenario.observed_intent))


class IntentMergeEnv(MergeEnv):
    """highway-env's merge road with the paper's intent-sharing scenario.

    Args:
        scenario: the `Scenario` run at every reset; None samples one from the training
            distribution at each reset, from the env's seeded `np_random`.
        sharing: whether sampled scenarios share the intent (ignored when `scenario` is given).
        config: highway-env config overrides.
        render_mode: None or "rgb_array" (past trajectories are drawn when rendering).

    A reset may also take ``options={"scenario": Scenario}`` for that episode only.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 2}

    def __init__(self, scenario: sc.Scenario | None = None, sharing: bool = True,
                 config: dict | None = None, render_mode: str | None = None) -> None:
        if scenario is not None and not isinstance(scenario, sc.Scenario):
            raise TypeError(f"scenario must be a jaxmerge Scenario or None, got {type(scenario)}")
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self._fixed_scenario = scenario
        self._sharing = bool(sharing)
        self.scenario = scenario or sc.Scenario.nominal("IDLE", sharing=self._sharing)
        config = dict(config or {})
        config.setdefault("show_trajectories", render_mode is not None)
        super().__init__(config=config, render_mode=render_mode)

    @classmethod
    def default_config(cls) -> dict:
        config = super().default_config()
        config.update({
            "action": {"type": "DiscreteMetaAction",
                       "target_speeds": list(sc.AV1_TARGET_SPEEDS)},
            "simulation_frequency": sc.SIMULATION_FREQUENCY,
            "policy_frequency": sc.POLICY_FREQUENCY,
            "neighbour_vehicles_connected_lanes": True,
            "screen_width": 1200,
            "screen_height": 200,
            "centering_position": [0.5, 0.5],
            "scaling": 2.6,
        })
        return config

    # ---------------------------------------------------------------------------- spaces
    def define_spaces(self) -> None:
        super().define_spaces()
        self.observation_type = IntentObservation(self)
        self.observation_space = self.observation_type.space()

    # ---------------------------------------------------------------------------- reset
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        options = dict(options or {})
        episode_scenario = options.pop("scenario", None)
        if episode_scenario is not None and not isinstance(episode_scenario, sc.Scenario):
            raise TypeError("options['scenario'] must be a jaxmerge Scenario")
        # gymnasium seeds self.np_random inside super().reset; draw the scenario after it, in
        # _reset, so that a seed fixes the episode.
        self._episode_scenario = episode_scenario
        return super().reset(seed=seed, options=options or None)

    def _reset(self) -> None:
        if self._episode_scenario is not None:
            self.scenario = self._episode_scenario
        elif self._fixed_scenario is not None:
            self.scenario = self._fixed_scenario
        else:
            self.scenario = sc.Scenario.sample(self.np_random, sharing=self._sharing)
        self.policy_steps = 0
        self.sender_fired = False
        self.merged = False
        self.merge_step = -1
        self._make_road()
        self._make_vehicles()

    def _make_road(self) -> None:
        super()._make_road()
        for lane in self.road.network.lanes_list():
            lane.speed_limit = sc.SPEED_LIMIT

    def _make_vehicles(self) -> None:
        road, scenario = self.road, self.scenario
        vehicles = []
        for slot, (lane, s, speed) in enumerate(
                zip(scenario.lanes, scenario.longitudinal, scenario.speeds, strict=True)):
            position = road.network.get_lane(sc.LANE_INDICES[lane]).position(s, 0.0)
            if slot == 0:
                vehicle = self.action_type.vehicle_class(road, position, speed=speed)
            elif slot == SENDER_SLOT:
                vehicle = MDPVehicle(road, position, speed=speed,
                                     target_speeds=sc.AV2_TARGET_SPEEDS)
                vehicle.color = VehicleGraphics.YELLOW
            else:
                vehicle = IDMVehicle(road, position, speed=speed)
            vehicles.append(vehicle)
        road.vehicles = vehicles
        self.vehicle = vehicles[0]

    # ---------------------------------------------------------------------------- step
    @property
    def sender(self) -> MDPVehicle:
        """AV 2, the intent sender."""
        return self.road.vehicles[SENDER_SLOT]

    def sender_action(self) -> int:
        """AV 2's action for the coming policy step (highway-env numbering), by the paper's rule:
        IDLE until the first policy step at which AV 2's x >= its trigger, then the committed
        action once, then IDLE."""
        if not self.sender_fired and self.sender.position[0] >= self.scenario.trigger_x:
            return sc.COMMITTED_ACTION[self.scenario.intent]
        return sc.ACTION_ID["IDLE"]

    def step(self, action):
        # `Discrete.contains` takes Python ints, numpy integer scalars and 0-d integer arrays;
        # a bool passes it as 0 / 1, so it is refused here explicitly (as are floats, strings).
        if isinstance(action, bool | np.bool_) or not self.action_space.contains(action):
            names = ", ".join(f"{i} {name}" for i, name in enumerate(sc.ACTIONS))
            raise ValueError(f"action {action!r} is not a meta-action: give an integer in "
                             f"0..{len(sc.ACTIONS) - 1} ({names})")
        sender_action = self.sender_action()
        if sender_action != sc.ACTION_ID["IDLE"]:
            # Applied before AV 1's action, on the first sub-step, as `action_type.act` is for
            # AV 1; the order between the two does not matter (each changes only itself).
            self.sender.act(sc.ACTIONS[sender_action])
            self.sender_fired = True
        self.time += 1 / self.config["policy_frequency"]
        self._simulate(action)
        self.policy_steps += 1
        terms, merge_info = self._reward_terms()
        reward = float(sum(terms.values()))
        sender_terms = self._sender_reward_terms()
        terminated = self._is_terminated()
        truncated = self._is_truncated() and not terminated
        obs = self.observation_type.observe()
        info = self._step_info(action, sender_action, terms, merge_info, sender_terms)
        return obs, reward, terminated, truncated, info

    def _sender_reward_terms(self) -> dict[str, float]:
        """AV 2's reward terms at the end of the policy step (`reward.sender_reward_terms`)."""
        terms = sender_reward_terms(np, speed=float(self.sender.speed),
                                    crashed=bool(self.sender.crashed))
        return {name: float(value) for name, value in terms.items()}

    def _reward_terms(self) -> tuple[dict[str, float], dict[str, Any]]:
        av1 = self.vehicle
        lane_id = sc.LANE_ID[av1.lane_index]
        merged_now = (not self.merged) and lane_id in sc.HIGHWAY_LANE_IDS
        # None where there is no value (not the merge step, or no such neighbour): NaN would
        # make two equal infos compare unequal (nan != nan), which `check_env` rejects.
        merge_info: dict[str, float | None] = dict.fromkeys(MERGE_INFO_KEYS)
        has_front = has_rear = False
        if merged_now:
            self.merged = True
            self.merge_step = self.policy_steps
            front, rear = self.road.neighbour_vehicles(av1, av1.lane_index)
            merge_info["speed_at_merge"] = float(av1.speed)
            if front is not None:
                has_front = True
                merge_info["front_gap"] = float(av1.lane_distance_to(front))
                merge_info["front_speed"] = float(front.speed)
            if rear is not None:
                has_rear = True
                merge_info["rear_gap"] = float(-av1.lane_distance_to(rear))
                merge_info["rear_speed"] = float(rear.speed)
        # `reward_terms` ignores the value of an absent neighbour's gap: any number does.
        given = {name: math.nan if value is None else value for name, value in merge_info.items()}
        terms = reward_terms(
            np, speed=float(av1.speed), on_right_lane=lane_id in sc.RIGHT_HIGHWAY_LANE_IDS,
            crashed=bool(av1.crashed), merged_now=merged_now, merge_step=self.policy_steps,
            has_front=has_front, front_gap=given["front_gap"], has_rear=has_rear,
            rear_gap=given["rear_gap"], rear_speed=given["rear_speed"])
        return {name: float(value) for name, value in terms.items()}, merge_info

    def _is_terminated(self) -> bool:
        return bool(self.vehicle.crashed or self.vehicle.position[0] > sc.TERMINAL_X)

    def _is_truncated(self) -> bool:
        return self.policy_steps >= sc.MAX_EPISODE_STEPS

    def _step_info(self, action, sender_action, terms, merge_info, sender_terms) -> dict:
        return {
            "action": int(action),
            "sender_action": int(sender_action),
            "policy_step": self.policy_steps,
            "rewards": terms,
            "sender_reward": float(sum(sender_terms.values())),  # AV 2's (the sender's)
            "sender_rewards": sender_terms,
            "merged": self.merged,
            "merge_step": self.merge_step,
            **merge_info,
            "av1_crashed": bool(self.vehicle.crashed),
            "av2_crashed": bool(self.sender.crashed),
            "speed": float(self.vehicle.speed),
            "crashed": bool(self.vehicle.crashed),
            "intent": self.scenario.intent,
            "trigger": self.scenario.trigger,
        }

    def _info(self, obs, action=None) -> dict:
        """The reset's info (`step` builds its own)."""
        return {"intent": self.scenario.intent, "trigger": self.scenario.trigger,
                "sharing": self.scenario.sharing, "policy_step": 0, "merged": False,
                "merge_step": -1, "av1_crashed": False, "av2_crashed": False}
