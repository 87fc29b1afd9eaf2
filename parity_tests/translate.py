"""A highway-env reference state as the JAX simulator's state, and the comparison of the two.

Both simulators are read into one flat form, a *snapshot*: a dict from field name to a numpy
array, with the same keys, shapes and units for either simulator (`snapshot_reference`,
`snapshot_jax`). `jax_state_from_reference` turns a reference snapshot into an `EnvState`;
`compare` gives, per field, the largest error (continuous fields) or the slots that differ
(discrete fields).

Fields (vehicle fields are (6,) or (6, 2), in `road.vehicles` slot order):

| field | shape | unit | highway-env | kind |
|---|---|---|---|---|
| position | (6, 2) | m | `v.position` | continuous |
| heading | (6,) | rad | `v.heading` | continuous |
| speed | (6,) | m/s | `v.speed` | continuous |
| target_speed | (6,) | m/s | `v.target_speed` | continuous |
| impact | (6, 2) | m | `v.impact` (zeros for None) | continuous |
| timer | (6,) | s | `IDMVehicle.timer` (0 for the two AVs, which have none) | continuous |
| lane | (6,) | id | `LANE_ID[v.lane_index]` | discrete |
| target_lane | (6,) | id | `LANE_ID[v.target_lane_index]` | discrete |
| crashed | (6,) | bool | `v.crashed` | discrete |
| has_impact | (6,) | bool | `v.impact is not None` | discrete |
| episode_return | () | reward | the sum of the episode's rewards (the caller's) | continuous |
| sender_return | () | reward | the sum of AV 2's rewards (the caller's) | continuous |
| sender_fired, merged | () | bool | `env.sender_fired[0]`, `env.merged[0]` | discrete |
| step_count, merge_step | () | policy steps | `env.policy_steps`, `env.merge_step[0]` | discrete |
| intent, trigger_x, sharing | () | id, m, bool | `env.scenario` | constant |
"""

from __future__ import annotations

import dataclasses
from collections.abc import Collection, Iterable, Mapping

import jax.numpy as jnp
import numpy as np
from highway_env.vehicle.behavior import IDMVehicle

from jaxmerge import scenario as sc
from jaxmerge.reference import IntentMergeEnv
from jaxmerge.state import EnvState, VehicleState

VEHICLE_CONTINUOUS = ("position", "heading", "speed", "target_speed", "impact", "timer")
VEHICLE_DISCRETE = ("lane", "target_lane", "crashed", "has_impact")
EPISODE_CONTINUOUS = ("episode_return", "sender_return")
EPISODE_DISCRETE = ("sender_fired", "merged", "step_count", "merge_step")
CONSTANT = ("intent", "trigger_x", "sharing")
CONTINUOUS = VEHICLE_CONTINUOUS + EPISODE_CONTINUOUS
DISCRETE = VEHICLE_DISCRETE + EPISODE_DISCRETE + CONSTANT
FIELDS = CONTINUOUS + DISCRETE
VEHICLE_FIELDS = VEHICLE_CONTINUOUS + VEHICLE_DISCRETE
UNITS = {"position": "m", "heading": "rad", "speed": "m/s", "target_speed": "m/s",
         "impact": "m", "timer": "s", "episode_return": "reward", "sender_return": "reward"}

Snapshot = dict[str, np.ndarray]


def snapshot_reference(env: IntentMergeEnv, episode_return: float = 0.0,
                       sender_return: float = 0.0) -> Snapshot:
    """The reference's state as a snapshot (float64). `episode_return` and `sender_return` are
    the caller's running sums of the rewards and of `info["sender_reward"]` (the reference env
    keeps neither)."""
    vehicles = env.road.vehicles
    if len(vehicles) != sc.NUM_VEHICLES:
        raise ValueError(f"the reference road holds {len(vehicles)} vehicles, expected "
                         f"{sc.NUM_VEHICLES}")

    def timer(v):
        return float(v.timer) if isinstance(v, IDMVehicle) else 0.0

    return {
        "position": np.array([v.position for v in vehicles], dtype=np.float64),
        "heading": np.array([v.heading for v in vehicles], dtype=np.float64),
        "speed": np.array([v.speed for v in vehicles], dtype=np.float64),
        "target_speed": np.array([v.target_speed for v in vehicles], dtype=np.float64),
        "impact": np.array([np.zeros(2) if v.impact is None else v.impact for v in vehicles],
                           dtype=np.float64),
        "timer": np.array([timer(v) for v in vehicles], dtype=np.float64),
        "lane": np.array([sc.LANE_ID[tuple(v.lane_index)] for v in vehicles], dtype=np.int32),
        "target_lane": np.array([sc.LANE_ID[tuple(v.target_lane_index)] for v in vehicles],
                                dtype=np.int32),
        "crashed": np.array([bool(v.crashed) for v in vehicles]),
        "has_impact": np.array([v.impact is not None for v in vehicles]),
        "episode_return": np.asarray(episode_return, dtype=np.float64),
        "sender_return": np.asarray(sender_return, dtype=np.float64),
        "sender_fired": np.asarray(bool(env.sender_fired[0])),
        "merged": np.asarray(bool(env.merged[0])),
        "step_count": np.asarray(env.policy_steps, dtype=np.int32),
        "merge_step": np.asarray(env.merge_step[0], dtype=np.int32),
        "intent": np.asarray(sc.INTENT_ID[env.scenario.intent], dtype=np.int32),
        "trigger_x": np.asarray(env.scenario.trigger_x, dtype=np.float64),
        "sharing": np.asarray(bool(env.scenario.sharing)),
    }


def snapshot_jax(state: EnvState) -> Snapshot:
    """A JAX `EnvState` (one environment, any float dtype) as a snapshot (floats as float64)."""
    v = state.vehicles
    values = {
        "position": v.position, "heading": v.heading, "speed": v.speed,
        "target_speed": v.target_speed, "impact": v.impact, "timer": v.timer, "lane": v.lane,
        "target_lane": v.target_lane, "crashed": v.crashed, "has_impact": v.has_impact,
        "episode_return": state.episode_return, "sender_return": state.sender_return,
        "sender_fired": state.sender_fired,
        "merged": state.merged, "step_count": state.step_count, "merge_step": state.merge_step,
        "intent": state.intent, "trigger_x": state.trigger_x, "sharing": state.sharing,
    }
    out = {}
    for name, value in values.items():
        value = np.asarray(value)
        out[name] = value.astype(np.float64) if np.issubdtype(value.dtype, np.floating) else value
    return out


def state_from_snapshot(snapshot: Mapping[str, np.ndarray], dtype=None) -> EnvState:
    """The `EnvState` holding a snapshot's values; floats cast to `dtype` (default: JAX's
    default float, float64 under `jax.enable_x64`)."""
    dtype = dtype or jnp.asarray(0.0).dtype

    def f(name):
        return jnp.asarray(snapshot[name], dtype)

    def i(name):
        return jnp.asarray(snapshot[name], jnp.int32)

    def b(name):
        return jnp.asarray(snapshot[name], bool)

    vehicles = VehicleState(position=f("position"), heading=f("heading"), speed=f("speed"),
                            lane=i("lane"), target_lane=i("target_lane"),
                            target_speed=f("target_speed"), crashed=b("crashed"),
                            impact=f("impact"), has_impact=b("has_impact"), timer=f("timer"))
    return EnvState(vehicles=vehicles, intent=i("intent"), trigger_x=f("trigger_x"),
                    sender_fired=b("sender_fired"), sharing=b("sharing"),
                    step_count=i("step_count"), merged=b("merged"), merge_step=i("merge_step"),
                    episode_return=f("episode_return"), sender_return=f("sender_return"))


def jax_state_from_reference(env: IntentMergeEnv, episode_return: float = 0.0,
                             dtype=None, sender_return: float = 0.0) -> EnvState:
    """The JAX `EnvState` equal to the reference env's current state (see the module table)."""
    return state_from_snapshot(snapshot_reference(env, episode_return, sender_return), dtype)


@dataclasses.dataclass(frozen=True)
class FieldDiff:
    """How one field differs between the two simulators.

    Attributes:
        field: the snapshot field.
        error: largest absolute difference (continuous fields, in the field's unit), or the
            number of differing entries (discrete fields).
        index: where the largest difference is (a numpy index; () for episode fields): for a
            vehicle field, index[0] is the vehicle slot.
        reference, jax: the two values there.
    """

    field: str
    error: float
    index: tuple[int, ...]
    reference: float
    jax: float

    def describe(self, continuous: Collection[str] = CONTINUOUS) -> str:
        """E.g. "speed of vehicle 3: reference 29.1, jax 29.2 (|error| 0.1 m/s)"."""
        where = ""
        if self.index:
            where = (f" of vehicle {self.index[0]}" if self.field in VEHICLE_FIELDS
                     else f" [{self.index[0]}]")
        if len(self.index) > 1:
            where += f" [{', '.join(str(i) for i in self.index[1:])}]"
        unit = UNITS.get(self.field, "")
        return (f"{self.field}{where}: reference {self.reference!r}, jax {self.jax!r}"
                + (f" (|error| {self.error:.3g} {unit})".replace(" )", ")")
                   if self.field in continuous else ""))


def field_errors(reference: Mapping[str, np.ndarray], jax_values: Mapping[str, np.ndarray],
                 fields: Iterable[str] = FIELDS,
                 continuous: Collection[str] = CONTINUOUS) -> dict[str, FieldDiff]:
    """Per field, the largest error (fields in `continuous`) or the count of differing entries
    (the others, compared exactly).

    Continuous fields compare |reference - jax|, with equal infinities (IDLE's trigger) and
    nan against nan (an absent merge gap) counted as equal; nan against a number is an
    infinite error.
    """
    out = {}
    for name in fields:
        ref = np.asarray(reference[name])
        got = np.asarray(jax_values[name])
        if ref.shape != got.shape:
            raise ValueError(f"{name}: reference shape {ref.shape}, jax shape {got.shape}")
        if name in continuous:
            same = (ref == got) | (np.isnan(ref) & np.isnan(got))
            with np.errstate(invalid="ignore"):  # inf - inf where `same` holds anyway
                diff = np.where(same, 0.0,
                                np.abs(ref.astype(np.float64) - got.astype(np.float64)))
            diff = np.where(np.isnan(diff), np.inf, diff)
            flat = int(np.argmax(diff)) if diff.ndim else 0
            index = np.unravel_index(flat, diff.shape) if diff.ndim else ()
            error = float(diff[index]) if diff.ndim else float(diff)
        else:
            differ = ref != got
            count = int(np.sum(differ))
            index = np.unravel_index(int(np.argmax(differ)), differ.shape) if differ.ndim else ()
            error = float(count)
        index = tuple(int(i) for i in index)
        out[name] = FieldDiff(name, error, index, ref[index].item(), got[index].item())
    return out


def failures(diffs: Mapping[str, FieldDiff], tolerances: Mapping[str, float],
             continuous: Collection[str] = CONTINUOUS) -> list[FieldDiff]:
    """The fields out of tolerance: continuous fields with error > tolerances[field] (a
    continuous field without a tolerance is an error), discrete fields with any difference."""
    out = []
    for name, diff in diffs.items():
        if name in continuous:
            if name not in tolerances:
                raise KeyError(f"no tolerance for the continuous field {name!r}")
            if not diff.error <= tolerances[name]:
                out.append(diff)
        elif diff.error > 0:
            out.append(diff)
    return out
