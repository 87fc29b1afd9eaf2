"""The intent-aware merge scenario: every constant both simulators share, and the `Scenario` value.

This module is the single place where the scenario is written down in code (in words, with
the reasons: docs/scenario.md): the road of highway-env's `MergeEnv`, the six vehicles and
where they start, the sender's intents and trigger positions, the receiver's reward
coefficients and the sender's (`SENDER_REWARD`, a decision made for the sender's choice of
intent). Both the highway-env reference (`jaxmerge.reference`) and the JAX simulator read from
here, so a change here changes both.

Units: metres, seconds, m/s, radians. Positions are world coordinates (x along the road,
y downwards on screen: the highway is at y = 0 and 4, the ramp below it at y = 14.5).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import numpy as np

# --------------------------------------------------------------------------------------------
# Road: highway-env `MergeEnv._make_road` (highway-env 1.12).
# --------------------------------------------------------------------------------------------
LANE_WIDTH = 4.0  # m, `AbstractLane.DEFAULT_WIDTH`
VEHICLE_LENGTH_FOR_LANES = 5.0  # m, `AbstractLane.VEHICLE_LENGTH` (used by on_lane / after_end)
SPEED_LIMIT = 30.0  # m/s on every lane (decision: highway-env's lane default is 20 m/s)

SECTION_ENDS = (150.0, 80.0, 80.0, 150.0)  # m: before, converging, merge, after (`ends`)
HIGHWAY_Y = (0.0, LANE_WIDTH)  # m: lane 0 (left) and lane 1 (right)
MERGE_ZONE = (230.0, 310.0)  # m: x range of the merge lane b-c 2 (paper: 230-310 m)
RAMP_Y = 6.5 + 4 + 4  # m: y of the straight ramp j-k (written as in MergeEnv)
SINE_AMPLITUDE = 3.25  # m
SINE_PULSATION = 2 * np.pi / (2 * SECTION_ENDS[1])  # rad/m
SINE_PHASE = np.pi / 2  # rad
# The sine lane k-b starts at ljk.position(150, -amplitude): its straight axis is at y = 11.25.
SINE_AXIS_Y = RAMP_Y - SINE_AMPLITUDE
# The merge lane b-c 2 starts at lkb.position(80, 0): evaluated with the same float arithmetic.
MERGE_LANE_Y = float(
    SINE_AXIS_Y + SINE_AMPLITUDE * np.sin(SINE_PULSATION * SECTION_ENDS[1] + SINE_PHASE)
)
OBSTACLE_POSITION = (sum(SECTION_ENDS[:3]), MERGE_LANE_Y)  # m: `Obstacle` at lbc.position(80, 0)

# The nine lanes, numbered in the order highway-env's `RoadNetwork.get_closest_lane_index`
# visits them (so that argmin ties break the same way). `Lane.kind` is "straight" or "sine".
LANE_INDICES: tuple[tuple[str, str, int], ...] = (
    ("a", "b", 0),
    ("a", "b", 1),
    ("b", "c", 0),
    ("b", "c", 1),
    ("b", "c", 2),
    ("c", "d", 0),
    ("c", "d", 1),
    ("j", "k", 0),
    ("k", "b", 0),
)
NUM_LANES = len(LANE_INDICES)
LANE_ID = {index: i for i, index in enumerate(LANE_INDICES)}


@dataclasses.dataclass(frozen=True)
class Lane:
    """One lane: a straight axis from (x0, y0) of `length` along +x, maybe with a sine offset."""

    index: tuple[str, str, int]
    x0: float  # m
    y0: float  # m, y of the straight axis
    length: float  # m
    forbidden: bool  # no vehicle may change *into* it
    sine: bool  # lateral offset amplitude * sin(pulsation * s + phase)


LANES: tuple[Lane, ...] = (
    Lane(("a", "b", 0), 0.0, HIGHWAY_Y[0], 230.0, False, False),
    Lane(("a", "b", 1), 0.0, HIGHWAY_Y[1], 230.0, False, False),
    Lane(("b", "c", 0), 230.0, HIGHWAY_Y[0], 80.0, False, False),
    Lane(("b", "c", 1), 230.0, HIGHWAY_Y[1], 80.0, False, False),
    Lane(("b", "c", 2), 230.0, MERGE_LANE_Y, 80.0, True, False),
    Lane(("c", "d", 0), 310.0, HIGHWAY_Y[0], 150.0, False, False),
    Lane(("c", "d", 1), 310.0, HIGHWAY_Y[1], 150.0, False, False),
    Lane(("j", "k", 0), 0.0, RAMP_Y, 150.0, True, False),
    Lane(("k", "b", 0), 150.0, SINE_AXIS_Y, 80.0, True, True),
)
HIGHWAY_LANE_IDS = tuple(LANE_ID[(f, t, i)] for f, t in (("a", "b"), ("b", "c"), ("c", "d"))
                         for i in (0, 1))
RIGHT_HIGHWAY_LANE_IDS = tuple(LANE_ID[(f, t, 1)] for f, t in (("a", "b"), ("b", "c"), ("c", "d")))

# --------------------------------------------------------------------------------------------
# Simulation and episode.
# --------------------------------------------------------------------------------------------
SIMULATION_FREQUENCY = 15  # Hz (highway-env default)
POLICY_FREQUENCY = 1  # Hz (highway-env default)
SUBSTEPS = SIMULATION_FREQUENCY // POLICY_FREQUENCY  # integration sub-steps per policy step
MAX_EPISODE_STEPS = 20  # policy steps, then truncated (decision)
TERMINAL_X = 370.0  # m: AV 1 past this x ends the episode (as `MergeEnv._is_terminated`)

# --------------------------------------------------------------------------------------------
# Actions and intents.
# --------------------------------------------------------------------------------------------
# highway-env's `DiscreteMetaAction` numbering, used for AV 1's action space everywhere.
ACTIONS = ("LANE_LEFT", "IDLE", "LANE_RIGHT", "FASTER", "SLOWER")
ACTION_ID = {name: i for i, name in enumerate(ACTIONS)}
# The paper's order of the intent vector's entries (not highway-env's action order).
INTENT_VECTOR_ORDER = ("IDLE", "LANE_LEFT", "LANE_RIGHT", "FASTER", "SLOWER")

INTENTS = ("IDLE", "LANE_LEFT", "FASTER", "SLOWER")
INTENT_ID = {name: i for i, name in enumerate(INTENTS)}
INTENT_VECTORS = {
    name: tuple(1.0 if a in ("IDLE", name) else 0.0 for a in INTENT_VECTOR_ORDER)
    for name in INTENTS
}
# The action AV 2 commits to (highway-env numbering); IDLE commits to nothing.
COMMITTED_ACTION = {"IDLE": ACTION_ID["IDLE"], "LANE_LEFT": ACTION_ID["LANE_LEFT"],
                    "FASTER": ACTION_ID["FASTER"], "SLOWER": ACTION_ID["SLOWER"]}
TRIGGERS: dict[str, tuple[float, ...]] = {
    "IDLE": (),
    "LANE_LEFT": (220.0, 250.0, 280.0),
    "FASTER": (190.0, 220.0, 250.0),
    "SLOWER": (160.0, 190.0, 220.0),
}
# The ten (intent, trigger) evaluation cases, in the row order of the paper's Table 1.
CASES: tuple[tuple[str, float | None], ...] = (("IDLE", None),) + tuple(
    (name, trigger) for name in INTENTS[1:] for trigger in TRIGGERS[name]
)
NO_TRIGGER = math.inf  # the trigger x of IDLE in array form: never reached

# --------------------------------------------------------------------------------------------
# Vehicles, in `road.vehicles` slot order: 0 AV 1 (receiver), 1 AV 2 (sender), 2-5 humans.
# --------------------------------------------------------------------------------------------
NUM_VEHICLES = 6
NUM_HUMANS = 4
AV1_TARGET_SPEEDS = (20.0, 25.0, 30.0)  # m/s, highway-env's `MDPVehicle.DEFAULT_TARGET_SPEEDS`
AV2_TARGET_SPEEDS = (20.0, 25.0, 30.0, 35.0, 40.0)  # m/s (decision: FASTER from 30 does something)

# Nominal starts (lane id, longitudinal position s on that lane in m, speed in m/s). A human's
# nominal s is at least HUMAN_S_JITTER from its lane's ends, so that jitter keeps it on the lane.
# AV 1 and AV 2 are fixed by the paper except AV 1's place on the ramp; the humans' placement is
# the project's decision, found by `scripts/search_placements.py` under the constraints of
# docs/scenario.md (a coarse greedy search from the provisional placement: AV 1 at 70 m, human 3
# at 120 m):
# - AV 1 at s = 45 m (grid 35-55 m): with it AV 1 at full speed reaches the merge zone level
#   with AV 2, so its best merge is behind AV 2 under IDLE / FASTER, in front under SLOWER, and
#   alongside AV 2 at its lane change under LANE_LEFT, as the paper's Figure 2 describes (at
#   50 m it already fits ahead of an IDLE AV 2; at 70 m it merges ahead under every intent).
# - human 3 (lane 1, ahead of AV 2) moved 120 -> 145 m: from 120 m, AV 2 at 35 m/s after FASTER
#   rear-ends it near step 19 when it starts 5 m nearer and 1 m/s slower.
# The figures: docs/scenario.md, "Is the scenario worth learning?" (`scripts/feasibility.py`,
# checked by tests/test_feasibility).
AV1_START = (LANE_ID[("j", "k", 0)], 45.0, 20.0)
AV2_START = (LANE_ID[("a", "b", 1)], 30.0, 30.0)
HUMAN_STARTS = (
    (LANE_ID[("a", "b", 0)], 70.0, 30.0),  # lane 0, 40 m ahead of AV 2
    (LANE_ID[("a", "b", 0)], 5.0, 29.0),  # lane 0, 25 m behind AV 2
    (LANE_ID[("a", "b", 1)], 145.0, 30.0),  # lane 1, 115 m ahead of AV 2
    (LANE_ID[("a", "b", 1)], 5.0, 28.0),  # lane 1, 25 m behind AV 2
)
HUMAN_S_JITTER = 5.0  # m, uniform +- around the nominal s (as MergeEnv)
HUMAN_SPEED_JITTER = 1.0  # m/s, uniform +- around the nominal speed (as MergeEnv)

# --------------------------------------------------------------------------------------------
# Observation (decision: fixed slots, absolute coordinates scaled to order one).
# --------------------------------------------------------------------------------------------
OBS_X_SCALE = 100.0  # m
OBS_Y_SCALE = 10.0  # m
OBS_V_SCALE = 30.0  # m/s
OBS_FEATURES_PER_VEHICLE = 4  # x, y, vx, vy
OBS_DIM = NUM_VEHICLES * OBS_FEATURES_PER_VEHICLE + len(INTENT_VECTOR_ORDER)


# --------------------------------------------------------------------------------------------
# Reward (paper, with the project's decisions: docs/scenario.md).
# --------------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class RewardCoefficients:
    """The paper's reward: r = r^s + r^l + r^c + r^m, r^m = r^q + r^f + r^r + r^e at the merge."""

    speed: float = 0.275  # beta^s
    right_lane: float = 0.1  # beta^l
    collision: float = -5.0  # beta^c
    quick_merge: float = 2.0  # beta^q
    front_gap: float = 0.5  # beta^f
    rear_gap: float = 0.5  # beta^r
    merge_speed: float = -1.0  # beta^e
    v_min: float = 20.0  # m/s
    v_max: float = 30.0  # m/s
    v_target: float = 30.0  # m/s, v*
    time_headway: float = 1.2  # s, t*_h
    min_gap: float = 0.1  # m, gaps are floored here before the log (decision)
    min_speed: float = 0.01  # m/s, headway speeds floored here (`utils.not_zero`'s eps)


REWARD = RewardCoefficients()


@dataclasses.dataclass(frozen=True)
class SenderRewardCoefficients:
    """AV 2's (the sender's) reward per policy step: r2 = r2^s + r2^c (decision).

    The paper gives AV 2 no reward (it follows its intent rule). For a sender that chooses its
    intent, the reward follows highway-env's `HighwayEnv._rewards` / `_reward` (highway_env/envs/
    highway_env.py), the library's reward for a vehicle driving on a highway:
    r2^s = speed * clip(lmap(v2, [v_min, v_max], [0, 1]), 0, 1) (its `high_speed_reward`) and
    r2^c = collision when AV 2 is crashed (its `collision_reward`). The coefficients are on
    the receiver's scale (the paper's beta^s and beta^c), so that AV 1's and AV 2's returns
    are comparable when a user weighs them (omega); no merge or lane terms (AV 2 does not
    merge; highway-env's `right_lane_reward` would pay AV 2 for refusing LANE_LEFT).

    v2 is AV 2's speed at the end of the policy step (m/s), as r^s reads AV 1's. highway-env
    maps the forward speed v cos(heading) instead (its GitHub issue #268, against rewarding
    zigzags); AV 2 turns only in its one lane change, by at most 0.056 rad at a policy step's end
    (measured on the reference, LANE_LEFT cases), where the two differ by < 7e-4 per step.
    """

    # highway-env's `high_speed_reward` coefficient (its default 0.4) at the paper's beta^s:
    # at v_max AV 2 earns per step what AV 1 earns at its own top speed, 30 m/s.
    speed: float = 0.275
    # highway-env's `collision_reward` (its default -1) at the paper's beta^c. Paid at every
    # policy step at whose end AV 2 is crashed, as r^c is for AV 1; a crash of AV 2 alone does
    # not end the episode (docs/scenario.md), so it is paid again at each remaining step.
    collision: float = -5.0
    # m/s: highway-env's `reward_speed_range`, here AV 2's target-speed range (20-40 m/s,
    # `AV2_TARGET_SPEEDS`), mapped to [0, 1] by `utils.lmap` and clipped, as `_rewards` does.
    v_min: float = AV2_TARGET_SPEEDS[0]
    v_max: float = AV2_TARGET_SPEEDS[-1]


SENDER_REWARD = SenderRewardCoefficients()


# --------------------------------------------------------------------------------------------
# The Scenario value.
# --------------------------------------------------------------------------------------------
def _check_intent(intent: str, trigger: float | None) -> float | None:
    if intent not in INTENTS:
        raise ValueError(f"unknown intent {intent!r}; allowed: {', '.join(INTENTS)}")
    if intent == "IDLE":
        if trigger is not None:
            raise ValueError(f"intent 'IDLE' takes no trigger, got trigger={trigger!r}")
        return None
    if trigger is None:
        raise ValueError(f"intent {intent!r} needs a trigger; allowed: {TRIGGERS[intent]}")
    trigger = float(trigger)
    if trigger not in TRIGGERS[intent]:
        raise ValueError(
            f"trigger {trigger!r} is not listed for intent {intent!r}; allowed: {TRIGGERS[intent]}"
        )
    return trigger


@dataclasses.dataclass(frozen=True)
class Scenario:
    """One episode's start: AV 2's intent and trigger, whether it is shared, and all six starts.

    Attributes:
        intent: one of `INTENTS`.
        trigger: AV 2's action-trigger x position (m), one of `TRIGGERS[intent]`; None for IDLE.
        sharing: whether AV 1 observes the intent vector (zeros when off).
        lanes: (6,) lane ids (see `LANE_INDICES`) in slot order.
        longitudinal: (6,) longitudinal positions s (m) along each vehicle's lane.
        speeds: (6,) initial speeds (m/s).
    """

    intent: str
    trigger: float | None
    sharing: bool
    lanes: tuple[int, ...]
    longitudinal: tuple[float, ...]
    speeds: tuple[float, ...]

    def __post_init__(self):
        object.__setattr__(self, "trigger", _check_intent(self.intent, self.trigger))
        object.__setattr__(self, "sharing", bool(self.sharing))
        for name in ("lanes", "longitudinal", "speeds"):
            value = tuple(getattr(self, name))
            if len(value) != NUM_VEHICLES:
                raise ValueError(f"{name} needs {NUM_VEHICLES} entries, got {len(value)}")
            object.__setattr__(self, name, value)
        for slot, lane in enumerate(self.lanes):
            # int() alone would turn a lane id of 1.5 into 1 without a word.
            if isinstance(lane, bool) or not isinstance(lane, int | np.integer | float) or (
                    not float(lane).is_integer()):
                raise ValueError(f"vehicle {slot}: lane id {lane!r} is not an integer")
        object.__setattr__(self, "lanes", tuple(int(lane) for lane in self.lanes))
        object.__setattr__(self, "longitudinal", tuple(float(s) for s in self.longitudinal))
        object.__setattr__(self, "speeds", tuple(float(v) for v in self.speeds))
        for slot, (lane, s, v) in enumerate(zip(self.lanes, self.longitudinal, self.speeds,
                                                strict=True)):
            if not 0 <= lane < NUM_LANES:
                raise ValueError(f"vehicle {slot}: lane id {lane} is not one of 0..{NUM_LANES - 1}"
                                 f" ({LANE_INDICES})")
            length = LANES[lane].length
            if not 0.0 <= s <= length:
                raise ValueError(f"vehicle {slot}: s = {s} m is off lane {LANE_INDICES[lane]}, "
                                 f"which runs over s in [0, {length}] m")
            if not math.isfinite(v) or not -40.0 <= v <= 40.0:
                raise ValueError(f"vehicle {slot}: speed {v} m/s is outside [-40, 40] m/s")

    # ----------------------------------------------------------------------------------------
    @property
    def intent_vector(self) -> tuple[float, ...]:
        """The paper's indicator vector i^2 over `INTENT_VECTOR_ORDER`."""
        return INTENT_VECTORS[self.intent]

    @property
    def observed_intent(self) -> tuple[float, ...]:
        """The auxiliary state z^{1<-2}: the intent vector when shared, zeros otherwise."""
        return self.intent_vector if self.sharing else (0.0,) * len(INTENT_VECTOR_ORDER)

    @property
    def trigger_x(self) -> float:
        """The trigger as a number: `NO_TRIGGER` (inf) for IDLE."""
        return NO_TRIGGER if self.trigger is None else self.trigger

    def positions(self) -> np.ndarray:
        """(6, 2) world positions (m) of the starts, as `lane.position(s, 0)`."""
        return np.array([lane_position(lane, s) for lane, s in zip(self.lanes, self.longitudinal,
                                                                   strict=True)])

    # ----------------------------------------------------------------------------------------
    @classmethod
    def nominal(cls, intent: str, trigger: float | None = None, sharing: bool = True) -> Scenario:
        """The start without jitter (the paper-comparable evaluation start)."""
        starts = (AV1_START, AV2_START) + HUMAN_STARTS
        return cls(
            intent=intent,
            trigger=trigger,
            sharing=sharing,
            lanes=tuple(start[0] for start in starts),
            longitudinal=tuple(start[1] for start in starts),
            speeds=tuple(start[2] for start in starts),
        )

    @classmethod
    def sample(
        cls,
        seed_or_rng: int | np.random.Generator | None = None,
        sharing: bool = True,
        intent: str | None = None,
        trigger: float | None = None,
    ) -> Scenario:
        """Draw a start from the training distribution.

        The intent is uniform over the four and its trigger uniform over its three (unless given);
        each human's s is jittered uniformly by +-HUMAN_S_JITTER m and its speed by
        +-HUMAN_SPEED_JITTER m/s, as `MergeEnv._make_vehicles` does.
        """
        rng = (seed_or_rng if isinstance(seed_or_rng, np.random.Generator)
               else np.random.default_rng(seed_or_rng))
        if intent is None:
            intent = INTENTS[int(rng.integers(len(INTENTS)))]
            if trigger is not None:
                raise ValueError("a trigger can only be given together with its intent")
        if intent != "IDLE" and trigger is None and intent in TRIGGERS:
            trigger = TRIGGERS[intent][int(rng.integers(len(TRIGGERS[intent])))]
        base = cls.nominal(intent, trigger, sharing)
        s_jitter = rng.uniform(-HUMAN_S_JITTER, HUMAN_S_JITTER, NUM_HUMANS)
        v_jitter = rng.uniform(-HUMAN_SPEED_JITTER, HUMAN_SPEED_JITTER, NUM_HUMANS)
        longitudinal = base.longitudinal[:2] + tuple(
            s + ds for s, ds in zip(base.longitudinal[2:], s_jitter, strict=True)
        )
        speeds = base.speeds[:2] + tuple(v + dv for v, dv in zip(base.speeds[2:], v_jitter,
                                                                 strict=True))
        return dataclasses.replace(base, longitudinal=longitudinal, speeds=speeds)


def lane_position(lane: int, s: float, lateral: float = 0.0) -> np.ndarray:
    """World position (m) of local coordinates (s, lateral) on a lane, as `lane.position`."""
    spec = LANES[lane]
    offset = lateral
    if spec.sine:
        offset = lateral + SINE_AMPLITUDE * np.sin(SINE_PULSATION * s + SINE_PHASE)
    return np.array([spec.x0 + s, spec.y0 + offset], dtype=np.float64)


def cases_for(intents: Sequence[str] = INTENTS) -> tuple[tuple[str, float | None], ...]:
    """The evaluation cases of the given intents, in Table 1's order."""
    return tuple(case for case in CASES if case[0] in intents)
