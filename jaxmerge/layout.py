"""The scenario as data: which vehicles start where, who sends an intent, who receives it.

A `Layout` is a frozen (hashable, static) description of one scenario on highway-env's merge
road: K receivers (meta-action vehicles driven by the agents), M senders (meta-action vehicles
driven by their committed intents, the paper's sender rule) and H humans (`IDMVehicle`), each
with a nominal start (lane, longitudinal position s, speed) and a uniform jitter. A sender's
intent and trigger are fixed or drawn per episode, as the paper draws them: the intent
uniformly over its allowed intents, then (for a non-IDLE intent) the trigger uniformly over
`scenario.TRIGGERS[intent]`, unless fixed.

Both simulators build their episodes from it: the JAX `jaxmerge.env.MultiAgentMerge`
and the highway-env reference `jaxmerge.reference.MultiAgentMergeEnv`. Vehicle
slots follow `road.vehicles` order: receivers 0..K-1, senders K..K+M-1, humans after them. On
the paper's layout (`PAPER`) that is slot 0 AV 1, slot 1 AV 2, slots 2-5 the humans, the order
of `scenario.py`. How to write one: docs/layouts.md.

    from jaxmerge.layout import Layout, Sender, Start
    mine = Layout(
        name="mine",
        receivers=(Start("j-k-0", 45, 20), Start("j-k-0", 15, 20)),
        senders=(Sender("a-b-1", 30, 30),),                  # intent and trigger drawn
        humans=(Start("a-b-0", 70, 30, 5, 1), Start("a-b-1", 145, 30, 5, 1)))

Units: metres, seconds, m/s.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from collections.abc import Sequence

import numpy as np

from jaxmerge import scenario as sc
from jaxmerge.kinematics import MAX_SPEED, VEHICLE_LENGTH, VEHICLE_WIDTH
from jaxmerge.observation import OBS_FEATURES, OBSERVATIONS, paper_dim

ROAD_END_X = sum(sc.SECTION_ENDS)  # m: x where the highway's last section c-d ends (460 m)
DEFAULT_OBSERVED_VEHICLES = 5  # highway-env Kinematics' `vehicles_count` default (ego included)
# The most vehicles a layout may hold. The road would take ~200 (its lanes hold a car every
# 5 m), but the simulator's loops over vehicles unroll over the static count and its collision
# pairs grow as the count's square, so the compile time grows faster than the count. One compile
# of a random-action rollout (64 envs, 16 policy steps, a fresh process, the 2-core CPU of
# docs/layouts.md under load 1-3.5, 2026-12-25): 16 vehicles (`crowded_ramp`, the largest shipped
# layout) 11 s, 24 22 s, 32 19-37 s, 48 174 s; 200 would compile for many minutes without a
# message. 32, twice the largest shipped layout, stays within about 3x its compile time.
MAX_VEHICLES = 32
# One senders' case: per sender its (intent, trigger x in m), the trigger None for IDLE.
Case = tuple[tuple[str, float | None], ...]


def case_label(case: Case) -> str:
    """'IDLE', 'LANE_LEFT@220', 'SLOWER@160+FASTER@190', ...: a case as written in tables."""
    return "+".join(name if trigger is None else f"{name}@{trigger:g}"
                    for name, trigger in case)


def _number(name: str, value) -> float:
    """`value` as a finite float, or a one-line ValueError naming `name`."""
    if isinstance(value, bool) or not isinstance(value, int | float | np.number):
        raise ValueError(f"{name} must be a number, got {value!r}")
    if not math.isfinite(float(value)):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return float(value)


def lane_id(lane) -> int:
    """A lane id from an id (int), a lane index tuple ("a", "b", 1) or a string "a-b-1"."""
    if isinstance(lane, str):
        parts = lane.split("-")
        if len(parts) != 3 or not parts[2].isdigit():
            raise ValueError(f"lane {lane!r}: write it 'from-to-index', e.g. 'a-b-1'")
        lane = (parts[0], parts[1], int(parts[2]))
    if isinstance(lane, tuple):
        if lane not in sc.LANE_ID:
            raise ValueError(f"lane {lane!r} is not on the merge road; lanes: {sc.LANE_INDICES}")
        return sc.LANE_ID[lane]
    if isinstance(lane, bool) or not isinstance(lane, int | np.integer):
        raise ValueError(f"lane {lane!r} is neither a lane id nor a lane index")
    if not 0 <= int(lane) < sc.NUM_LANES:
        raise ValueError(f"lane id {lane} is not one of 0..{sc.NUM_LANES - 1}")
    return int(lane)


@dataclasses.dataclass(frozen=True)
class Start:
    """One vehicle's nominal start and its jitter.

    Attributes:
        lane: lane id, index tuple or "from-to-index" string (stored as the id).
        s: longitudinal position on the lane (m).
        speed: initial speed (m/s).
        s_jitter: half-width (m) of the uniform jitter of s at each episode.
        speed_jitter: half-width (m/s) of the uniform jitter of the speed.
    """

    lane: int
    s: float
    speed: float
    s_jitter: float = 0.0
    speed_jitter: float = 0.0

    def __post_init__(self):
        object.__setattr__(self, "lane", lane_id(self.lane))
        for name in ("s", "speed", "s_jitter", "speed_jitter"):
            object.__setattr__(self, name, _number(name, getattr(self, name)))
        for name in ("s_jitter", "speed_jitter"):  # half-widths
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0 (a half-width), got {getattr(self, name)}")

    @property
    def x_range(self) -> tuple[float, float]:
        """The x (m) of its centre over the jitter (every lane runs along +x)."""
        x0 = sc.LANES[self.lane].x0
        return x0 + self.s - self.s_jitter, x0 + self.s + self.s_jitter


@dataclasses.dataclass(frozen=True)
class Sender(Start):
    """A sender's start, its intent and trigger.

    Attributes:
        intent: one of `scenario.INTENTS` (fixed), a tuple of them (drawn uniformly per
            episode) or None (drawn over all four, as the paper).
        trigger: the x (m) at which the sender takes its committed action (fixed; any x on
            the road ahead of its start), or None: drawn uniformly over
            `scenario.TRIGGERS[intent]` per episode. Only with a fixed, non-IDLE intent.
    """

    intent: str | tuple[str, ...] | None = None
    trigger: float | None = None

    def __post_init__(self):
        super().__post_init__()
        if self.intent is not None and not isinstance(self.intent, str | tuple | list):
            raise ValueError(f"intent must be None, an intent's name or a tuple of them, got "
                             f"{self.intent!r}")
        intents = sc.INTENTS if self.intent is None else (
            (self.intent,) if isinstance(self.intent, str) else tuple(self.intent))
        if not intents:
            raise ValueError("intent: give at least one intent (None draws all four)")
        for name in intents:
            if name not in sc.INTENTS:
                raise ValueError(f"intent: unknown intent {name!r}; allowed: "
                                 f"{', '.join(sc.INTENTS)}")
        if len(set(intents)) != len(intents):
            raise ValueError(f"intent: {intents} lists an intent twice")
        object.__setattr__(self, "intent", self.intent if self.intent is None or isinstance(
            self.intent, str) else intents)
        if self.trigger is not None:
            if len(intents) != 1 or intents[0] == "IDLE":
                raise ValueError("trigger: a fixed trigger needs one fixed, non-IDLE intent")
            object.__setattr__(self, "trigger", _number("trigger", self.trigger))

    @property
    def intents(self) -> tuple[str, ...]:
        """The intents drawn from (uniformly), in `scenario.INTENTS` numbering order given."""
        if self.intent is None:
            return sc.INTENTS
        return (self.intent,) if isinstance(self.intent, str) else self.intent

    def triggers(self, intent: str) -> tuple[float, ...]:
        """The triggers drawn from (uniformly) under `intent`; () for IDLE."""
        if intent == "IDLE":
            return ()
        return (self.trigger,) if self.trigger is not None else sc.TRIGGERS[intent]


@dataclasses.dataclass(frozen=True)
class Episode:
    """One episode's start of a layout (host side, what both simulators are built from).

    Attributes:
        intents: (M,) the senders' intents (names).
        triggers: (M,) their trigger x (m); None for IDLE.
        sharing: whether the receivers observe the senders' intents.
        lanes, longitudinal, speeds: (N,) per slot: lane id, s (m), speed (m/s).
    """

    intents: tuple[str, ...]
    triggers: tuple[float | None, ...]
    sharing: bool
    lanes: tuple[int, ...]
    longitudinal: tuple[float, ...]
    speeds: tuple[float, ...]

    @property
    def trigger_x(self) -> tuple[float, ...]:
        return tuple(sc.NO_TRIGGER if t is None else t for t in self.triggers)

    def scenario(self) -> sc.Scenario:
        """The single-agent `Scenario` of the same start (one receiver, one sender, four humans
        only: the paper's counts)."""
        if len(self.intents) != 1 or len(self.lanes) != sc.NUM_VEHICLES:
            raise ValueError("only an episode with the paper's vehicle counts is a Scenario")
        return sc.Scenario(self.intents[0], self.triggers[0], self.sharing, self.lanes,
                           self.longitudinal, self.speeds)


# The vehicle groups, in slot order (`road.vehicles`' order: receivers, senders, humans).
VEHICLE_GROUPS = ("receivers", "senders", "humans")


@dataclasses.dataclass(frozen=True)
class Layout:
    """A scenario on the merge road, as data (see the module docstring).

    Attributes:
        name: a short name (the key in `LAYOUTS`).
        receivers: (K >= 1) starts of the merging receivers, driven by the agents.
        senders: (M >= 0) the senders, each with its intent and trigger.
        humans: (H >= 1) the `IDMVehicle`s' starts; K + M + H <= `MAX_VEHICLES`.
        receiver_target_speeds, sender_target_speeds: their `MDPVehicle` target speeds (m/s),
            two or more, increasing, in [0, MAX_SPEED].
        observed_vehicles: rows of each receiver's Kinematics observation (itself included),
            1..MAX_VEHICLES + 1 (a row per object: the vehicles and the obstacle; rows beyond
            the objects are zeros).
        observation: what each receiver observes (`observation.OBSERVATIONS`): "kinematics"
            (highway-env's Kinematics rows with the intent columns, `observed_vehicles` rows)
            or "paper" (the paper's fixed-slot vector; one receiver only, as it has no row
            saying which vehicle is the observer).

    Every field is checked at construction: a bad one is a one-line ValueError naming it, the
    value and the rule.
    """

    name: str
    receivers: tuple[Start, ...]
    senders: tuple[Sender, ...]
    humans: tuple[Start, ...]
    receiver_target_speeds: tuple[float, ...] = sc.AV1_TARGET_SPEEDS
    sender_target_speeds: tuple[float, ...] = sc.AV2_TARGET_SPEEDS
    observed_vehicles: int = DEFAULT_OBSERVED_VEHICLES
    observation: str = "kinematics"

    def __post_init__(self):
        if not isinstance(self.name, str) or not self.name.isprintable() or not self.name:
            raise ValueError(f"name must be a non-empty one-line string, got {self.name!r}")
        for group, kind in (("receivers", Start), ("senders", Sender), ("humans", Start)):
            value = getattr(self, group)
            if not isinstance(value, tuple | list):
                raise ValueError(f"{group}: give a tuple of {kind.__name__}s, got "
                                 f"{type(value).__name__}")
            for i, start in enumerate(value):
                # A Sender is a Start too: among receivers or humans its intent would be lost.
                if not isinstance(start, kind) or (kind is Start and isinstance(start, Sender)):
                    raise ValueError(f"{group}[{i}]: expected a {kind.__name__}, got "
                                     f"{type(start).__name__}")
            object.__setattr__(self, group, tuple(value))
        if not self.receivers:
            raise ValueError("receivers: a layout needs at least one receiver, got 0")
        if not self.humans:
            raise ValueError("humans: a layout needs at least one human, got 0")
        if self.num_vehicles > MAX_VEHICLES:
            raise ValueError(
                f"receivers, senders, humans: {self.num_vehicles} vehicles "
                f"({self.num_receivers} + {self.num_senders} + {self.num_humans}); a layout "
                f"holds at most {MAX_VEHICLES} (MAX_VEHICLES: the compile time grows faster "
                "than the count, 48 vehicles took 3 minutes)")
        for name in ("receiver_target_speeds", "sender_target_speeds"):
            value = getattr(self, name)
            if not isinstance(value, tuple | list):
                raise ValueError(f"{name} must be a tuple of speeds (m/s), got {value!r}")
            speeds = tuple(_number(f"{name}[{i}]", v) for i, v in enumerate(value))
            if (len(speeds) < 2 or any(b <= a for a, b in zip(speeds, speeds[1:], strict=False))
                    or speeds[0] < 0 or speeds[-1] > MAX_SPEED):
                raise ValueError(f"{name} must be two or more increasing speeds in "
                                 f"[0, {MAX_SPEED:g}] m/s, got {speeds}")
            object.__setattr__(self, name, speeds)
        rows = self.observed_vehicles
        if isinstance(rows, np.integer):
            rows = int(rows)
        if isinstance(rows, bool) or not isinstance(rows, int) or not (
                1 <= rows <= MAX_VEHICLES + 1):
            raise ValueError(f"observed_vehicles must be an int in 1..{MAX_VEHICLES + 1} (a row "
                             f"per object at most), got {self.observed_vehicles!r}")
        object.__setattr__(self, "observed_vehicles", rows)
        if self.observation not in OBSERVATIONS:
            raise ValueError(f"observation must be one of {', '.join(OBSERVATIONS)}, got "
                             f"{self.observation!r}")
        if self.observation == "paper" and self.num_receivers != 1:
            raise ValueError(f"observation 'paper' is for one receiver (its fixed slots do not "
                             f"say which vehicle observes), got {self.num_receivers}")
        self._check_starts()
        self._check_triggers()

    # ----------------------------------------------------------------------------- checks
    def named_starts(self) -> list[tuple[str, Start]]:
        """(field name, start) per slot, in slot order."""
        return ([(f"receivers[{i}]", s) for i, s in enumerate(self.receivers)]
                + [(f"senders[{i}]", s) for i, s in enumerate(self.senders)]
                + [(f"humans[{i}]", s) for i, s in enumerate(self.humans)])

    def _check_starts(self):
        named = self.named_starts()
        for name, start in named:
            length = sc.LANES[start.lane].length
            lo, hi = start.s - start.s_jitter, start.s + start.s_jitter
            if lo < 0 or hi > length:
                raise ValueError(
                    f"{name}.s: {start.s} +- {start.s_jitter} m is off lane "
                    f"{sc.LANE_INDICES[start.lane]}, which runs over s in [0, {length}] m")
            vlo, vhi = start.speed - start.speed_jitter, start.speed + start.speed_jitter
            if vlo < 0 or vhi > MAX_SPEED:
                raise ValueError(f"{name}.speed: {start.speed} +- {start.speed_jitter} m/s is "
                                 f"outside [0, {MAX_SPEED:g}] m/s")
        # Two rectangles heading along +x overlap when their centres are closer than a
        # length along x and a width across (the lanes here are straight at their starts,
        # the sine lane aside, where its y at the jittered s range is used).
        for i, (name_a, a) in enumerate(named):
            ya = _y_range(a)
            for name_b, b in named[i + 1:]:
                yb = _y_range(b)
                if ya[0] - yb[1] >= VEHICLE_WIDTH or yb[0] - ya[1] >= VEHICLE_WIDTH:
                    continue
                (a_lo, a_hi), (b_lo, b_hi) = a.x_range, b.x_range
                if a_lo - b_hi < VEHICLE_LENGTH and b_lo - a_hi < VEHICLE_LENGTH:
                    raise ValueError(
                        f"{name_b}: its start overlaps {name_a}'s (x {b_lo:g}-{b_hi:g} m and "
                        f"{a_lo:g}-{a_hi:g} m with jitter; cars are {VEHICLE_LENGTH:g} m "
                        "long)")

    def _check_triggers(self):
        for i, sender in enumerate(self.senders):
            start_x = sender.x_range[1]
            for intent in sender.intents:
                for trigger in sender.triggers(intent):
                    if not start_x < trigger <= ROAD_END_X:
                        raise ValueError(
                            f"senders[{i}].trigger: {trigger:g} m ({intent}) is off the road "
                            f"ahead of the sender: it needs {start_x:g} < x <= {ROAD_END_X:g} m")

    # ----------------------------------------------------------------------------- counts
    @property
    def num_receivers(self) -> int:
        return len(self.receivers)

    @property
    def num_senders(self) -> int:
        return len(self.senders)

    @property
    def num_humans(self) -> int:
        return len(self.humans)

    @property
    def num_controlled(self) -> int:
        """The meta-action (`MDPVehicle`) slots: receivers then senders."""
        return self.num_receivers + self.num_senders

    @property
    def num_vehicles(self) -> int:
        return self.num_controlled + self.num_humans

    @property
    def starts(self) -> tuple[Start, ...]:
        return self.receivers + self.senders + self.humans

    @property
    def receiver_slots(self) -> np.ndarray:
        return np.arange(self.num_receivers)

    @property
    def sender_slots(self) -> np.ndarray:
        return np.arange(self.num_receivers, self.num_controlled)

    def group_slices(self) -> dict[str, slice]:
        """The slots of each of `VEHICLE_GROUPS`."""
        k, c = self.num_receivers, self.num_controlled
        return {"receivers": slice(0, k), "senders": slice(k, c),
                "humans": slice(c, self.num_vehicles)}

    def slot_names(self) -> list[str]:
        """(N,) a name per vehicle slot: "receiver 1".., "sender 1".., "human 1".. (1-based, as
        the layout tables number the senders)."""
        return [f"{group[:-1]} {i + 1}" for group, part in self.group_slices().items()
                for i in range(part.stop - part.start)]

    def count_by_group(self, slot_flags) -> dict[str, np.ndarray]:
        """{group: (...) how many of its vehicles are flagged} from (..., N) per-slot flags
        (e.g. which vehicles crashed)."""
        return {group: np.sum(np.asarray(slot_flags)[..., part], axis=-1)
                for group, part in self.group_slices().items()}

    @property
    def obs_shape(self) -> tuple[int, ...]:
        """One receiver's observation shape: (observed_vehicles, 10) for "kinematics",
        (4 N + 5 M,) for "paper"."""
        if self.observation == "paper":
            return (paper_dim(self.num_vehicles, self.num_senders),)
        return (self.observed_vehicles, OBS_FEATURES)

    @property
    def target_speeds(self) -> tuple[tuple[float, ...], ...]:
        """Per meta-action slot, its target speeds (m/s)."""
        return ((self.receiver_target_speeds,) * self.num_receivers
                + (self.sender_target_speeds,) * self.num_senders)

    # ----------------------------------------------------------------------------- cases
    @property
    def cases(self) -> tuple[Case, ...]:
        """Every combination of the senders' (intent, trigger) cases, one tuple per combination
        (one (intent, trigger) pair per sender; trigger None for IDLE), the first sender's
        varying slowest. On `PAPER` the order of `scenario.CASES`."""
        per_sender = [[(name, trigger) for name in sender.intents
                       for trigger in (sender.triggers(name) or (None,))]
                      for sender in self.senders]
        return tuple(itertools.product(*per_sender))

    def case_arrays(self, cases: Sequence[Case] | None = None) -> tuple[np.ndarray, np.ndarray]:
        """The cases (default `cases`) as arrays: (C, M) int32 intent ids and (C, M) trigger x
        (m; inf for IDLE)."""
        cases = self.cases if cases is None else tuple(cases)
        m = self.num_senders
        intents = np.array([[sc.INTENT_ID[name] for name, _ in case] for case in cases],
                           np.int32).reshape(len(cases), m)
        triggers = np.array([[sc.NO_TRIGGER if t is None else t for _, t in case]
                             for case in cases]).reshape(len(cases), m)
        return intents, triggers

    def case_weights(self, cases: Sequence[Case] | None = None) -> np.ndarray:
        """(C,) the probability `reset` gives each case (default `cases`), renormalised over
        the cases given: per sender, its intent uniform over its own, then the trigger uniform
        over the intent's; the senders independent. On `PAPER`: IDLE 1/4, every other case
        1/12."""
        cases = self.cases if cases is None else tuple(cases)
        weights = np.array([np.prod([1.0 / len(sender.intents)
                                     / max(len(sender.triggers(name)), 1)
                                     for sender, (name, _) in zip(self.senders, case,
                                                                  strict=True)])
                            for case in cases])
        return weights / weights.sum()

    # ----------------------------------------------------------------------------- episodes
    def nominal(self, intents: Sequence[str] | None = None,
                triggers: Sequence[float | None] | None = None,
                sharing: bool = True) -> Episode:
        """The start without jitter; the senders' intents and triggers given (each sender's
        fixed ones where it has them; its first allowed intent and first trigger otherwise)."""
        if intents is None:
            intents = tuple(s.intents[0] for s in self.senders)
        intents = tuple(intents)
        if triggers is None:
            triggers = tuple((s.triggers(name) or (None,))[0]
                             for s, name in zip(self.senders, intents, strict=True))
        return self._episode(intents, tuple(triggers), sharing,
                             np.zeros(self.num_vehicles), np.zeros(self.num_vehicles))

    def sample(self, seed_or_rng: int | np.random.Generator | None = None,
               sharing: bool = True) -> Episode:
        """Draw an episode's start: per sender (in order) its intent, then its trigger; then
        the humans' s jitter, their speed jitter, and (only where some are non-zero) the
        receivers' and senders' jitters. On `PAPER` this draws what `Scenario.sample` does
        from the same generator."""
        rng = (seed_or_rng if isinstance(seed_or_rng, np.random.Generator)
               else np.random.default_rng(seed_or_rng))
        intents, triggers = [], []
        for sender in self.senders:
            intent = sender.intents[int(rng.integers(len(sender.intents)))]
            options = sender.triggers(intent)
            intents.append(intent)
            triggers.append(options[int(rng.integers(len(options)))] if options else None)
        ds, dv = self.draw_jitter(rng)
        return self._episode(tuple(intents), tuple(triggers), sharing, ds, dv)

    def draw_jitter(self, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """(N,) s and speed offsets drawn uniformly within each vehicle's jitter."""
        def draw(starts, attr):
            half = np.array([getattr(s, attr) for s in starts])
            return rng.uniform(-half, half, len(starts))
        humans = self.humans
        controlled = self.receivers + self.senders
        ds_h, dv_h = draw(humans, "s_jitter"), draw(humans, "speed_jitter")
        ds_c = dv_c = np.zeros(len(controlled))
        if any(s.s_jitter or s.speed_jitter for s in controlled):
            ds_c, dv_c = draw(controlled, "s_jitter"), draw(controlled, "speed_jitter")
        return np.concatenate([ds_c, ds_h]), np.concatenate([dv_c, dv_h])

    def _episode(self, intents, triggers, sharing, ds, dv) -> Episode:
        if len(intents) != self.num_senders or len(triggers) != self.num_senders:
            raise ValueError(f"intents, triggers: need {self.num_senders} each")
        for i, (sender, intent, trigger) in enumerate(zip(self.senders, intents, triggers,
                                                          strict=True)):
            if intent not in sender.intents:
                raise ValueError(f"senders[{i}].intent: {intent!r} is not one of "
                                 f"{sender.intents}")
            if (trigger is None) != (intent == "IDLE"):
                raise ValueError(f"senders[{i}].trigger: {trigger!r} does not fit {intent}")
        starts = self.starts
        return Episode(
            intents=intents, triggers=tuple(None if t is None else float(t) for t in triggers),
            sharing=bool(sharing), lanes=tuple(s.lane for s in starts),
            longitudinal=tuple(float(s.s + d) for s, d in zip(starts, ds, strict=True)),
            speeds=tuple(float(s.speed + d) for s, d in zip(starts, dv, strict=True)))


def _y_range(start: Start) -> tuple[float, float]:
    lane = sc.LANES[start.lane]
    if not lane.sine:
        return lane.y0, lane.y0
    s = np.linspace(start.s - start.s_jitter, start.s + start.s_jitter, 9)
    y = [sc.lane_position(start.lane, float(v))[1] for v in s]
    return min(y), max(y)


# --------------------------------------------------------------------------------------------
# Shipped layouts.
# --------------------------------------------------------------------------------------------
def _human(lane: str, s: float, speed: float) -> Start:
    return Start(lane, s, speed, sc.HUMAN_S_JITTER, sc.HUMAN_SPEED_JITTER)


PAPER = Layout(
    name="paper",
    receivers=(Start(*sc.AV1_START),),
    senders=(Sender(*sc.AV2_START),),
    humans=tuple(Start(lane, s, v, sc.HUMAN_S_JITTER, sc.HUMAN_SPEED_JITTER)
                 for lane, s, v in sc.HUMAN_STARTS),
)
# The paper's layout as `IntentMerge` and `IntentMergeEnv` present it: its one receiver observes
# the paper's fixed-slot vector (`observation.observe`). Not in `LAYOUTS`: the layout commands
# run `PAPER` with Kinematics rows like every layout.
PAPER_SINGLE = dataclasses.replace(PAPER, observation="paper")

# Two receivers on the ramp (the paper's AV 1 and one 30 m behind it), two senders: the paper's
# AV 2, and a second one in lane 0 where the paper's first human starts (s = 70 m, 40 m ahead
# of AV 2); that human moves 200 m ahead of it (b-c lane 0). The second sender draws IDLE or
# FASTER only: its SLOWER would slow lane 0 in front of AV 2's blind LANE_LEFT, and LANE_LEFT
# from lane 0 does nothing. (With the second sender 120 m ahead of a human in lane 0, that
# human's IDM settles below 30 m/s and AV 2's LANE_LEFT behind it rear-ends it in 12 % of
# jittered starts: `planning.feasibility.sender_crash_rates`.)
TWO_BY_TWO = Layout(
    name="two_by_two",
    receivers=(Start(*sc.AV1_START), Start("j-k-0", 15.0, 20.0)),
    senders=(Sender(*sc.AV2_START), Sender("a-b-0", 70.0, 30.0, intent=("IDLE", "FASTER"))),
    humans=(_human("b-c-0", 40.0, 30.0),) + PAPER.humans[1:],
)

# Three receivers 30 m apart on the ramp, the paper's sender, the paper's four humans and four
# more far ahead (x 270-410 m), where the sender's FASTER (35 m/s) cannot reach them.
ONE_BY_THREE = Layout(
    name="one_by_three",
    receivers=(Start("j-k-0", 75.0, 20.0), Start(*sc.AV1_START), Start("j-k-0", 15.0, 20.0)),
    senders=(Sender(*sc.AV2_START),),
    humans=PAPER.humans + (_human("b-c-0", 40.0, 30.0), _human("c-d-0", 50.0, 30.0),
                           _human("c-d-1", 30.0, 30.0), _human("c-d-1", 100.0, 30.0)),
)

# 13 vehicles: the three receivers of ONE_BY_THREE, the two senders of TWO_BY_TWO, eight
# humans: TWO_BY_TWO's four and four far ahead (x 340-420 m), spaced 70 m or more.
DENSE = Layout(
    name="dense",
    receivers=ONE_BY_THREE.receivers,
    senders=TWO_BY_TWO.senders,
    humans=TWO_BY_TWO.humans + (_human("c-d-0", 40.0, 30.0), _human("c-d-0", 110.0, 30.0),
                                _human("c-d-1", 30.0, 30.0), _human("c-d-1", 100.0, 30.0)),
)

# 16 vehicles: six receivers 25 m apart along the whole ramp (s = 10-135 m), DENSE's senders
# and humans. Beyond DENSE's humans, places where a blind sender stays safe are scarce on this
# road; the extra vehicles are receivers, which a sender never meets while they are held back.
CROWDED_RAMP = Layout(
    name="crowded_ramp",
    receivers=tuple(Start("j-k-0", s, 20.0) for s in (135.0, 110.0, 85.0, 60.0, 35.0, 10.0)),
    senders=DENSE.senders,
    humans=DENSE.humans,
)

LAYOUTS: dict[str, Layout] = {layout.name: layout for layout in
                              (PAPER, TWO_BY_TWO, ONE_BY_THREE, DENSE, CROWDED_RAMP)}


def layout_named(layout: Layout | str) -> Layout:
    """`layout` itself, or the shipped layout of that name; a one-line ValueError listing
    `LAYOUTS` otherwise (the adapters' constructors take either)."""
    if isinstance(layout, Layout):
        return layout
    if isinstance(layout, str) and layout in LAYOUTS:
        return LAYOUTS[layout]
    raise ValueError(f"layout must be a Layout or one of {', '.join(LAYOUTS)}, got {layout!r}")
