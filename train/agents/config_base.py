"""What every learner's config shares: a frozen dataclass that names its algorithm, checks
every field's type and range, takes the CLIs' `--set FIELD=VALUE` settings, and round-trips
through a JSON-ready dict (config.json, checkpoints).

A learner's config subclasses `LearnerConfig` as a frozen dataclass, sets `algorithm` and
`RULES` (per field, the `Range` its numbers lie in or the collection of its allowed values),
and calls `super().__post_init__()` first in its own `__post_init__`, before its checks across
fields. It may set `ADDED_FIELDS` (the fields added after its first files were written, with
the values those runs had) and `NESTED` (the fields that hold another learner's config, such
as the intent-choice learner's receiver).

The field checks read the type annotations: bool, int, float, str, `tuple[X, ...]`,
`X | None` and a nested `LearnerConfig`. A bool takes only True or False, an int no float, a
float a finite int or float (stored as a float); numpy scalars are stored as Python's, lists
as tuples (hashable: part of the compiled program's key). A refusal is a one-line
`FieldError` naming the field, its rule and the value.
"""

from __future__ import annotations

import dataclasses
import difflib
import functools
import json
import math
import types
import typing
from collections.abc import Collection, Iterable
from typing import Any, ClassVar

import numpy as np


@dataclasses.dataclass(frozen=True)
class Range:
    """The interval a number (or each entry of a tuple) must lie in; None: no bound."""

    low: float | None = None
    high: float | None = None
    low_open: bool = False
    high_open: bool = False

    def __contains__(self, value: float) -> bool:
        above = self.low is None or (value > self.low if self.low_open else value >= self.low)
        below = self.high is None or (value < self.high if self.high_open else value <= self.high)
        return above and below

    def bounds(self) -> str:
        """">= 1", "> 0", "in (0, 1]"."""
        if self.high is None:
            return f"{'>' if self.low_open else '>='} {self.low:g}"
        if self.low is None:
            return f"{'<' if self.high_open else '<='} {self.high:g}"
        return (f"in {'(' if self.low_open else '['}{self.low:g}, "
                f"{self.high:g}{')' if self.high_open else ']'}")

    def __str__(self) -> str:
        """The rule after "must": "be >= 1", "lie in (0, 1]"."""
        bounds = self.bounds()
        return ("lie " if bounds.startswith("in") else "be ") + bounds


AT_LEAST_ONE = Range(1)  # counts
NON_NEGATIVE = Range(0)
POSITIVE = Range(0, low_open=True)  # learning rates, clips, epsilons of optimisers
UNIT = Range(0, 1)  # probabilities, discounts, trace parameters
SHARE = Range(0, 1, low_open=True)  # shares of a run (a decay over none of it is no decay)

Rule = Range | Collection  # a Range, or the allowed values (a tuple, or a dict's keys)


class FieldError(ValueError):
    """A field's value breaks its type or rule: "<name> must <rule>, got <value>"."""

    def __init__(self, name: str, rule: str, value: Any):
        self.name, self.rule = name, rule
        super().__init__(f"{name} must {rule}, got {_shown(value)}")


def _shown(value: Any) -> str:
    """A value as one line: a string as typed, else its JSON (as `--set` takes it)."""
    if isinstance(value, str):
        return value if value and value.isprintable() else repr(value)
    try:
        return json.dumps(list(value) if isinstance(value, tuple) else value)
    except (TypeError, ValueError):
        return repr(value)


@dataclasses.dataclass(frozen=True)
class FieldType:
    """A field's annotation as the checks read it.

    Attributes:
        scalar: bool, int, float, str or a `LearnerConfig` subclass.
        many: a tuple of any (non-zero) length of `scalar`s.
        optional: None is allowed too.
    """

    scalar: type
    many: bool = False
    optional: bool = False

    @classmethod
    def of(cls, hint: Any) -> FieldType:
        args = typing.get_args(hint)
        if typing.get_origin(hint) in (types.UnionType, typing.Union) and type(None) in args:
            (inner,) = (arg for arg in args if arg is not type(None))
            return dataclasses.replace(cls.of(inner), optional=True)
        if (typing.get_origin(hint) is tuple and len(args) == 2 and args[1] is Ellipsis
                and args[0] in (int, float)):
            return cls(args[0], many=True)
        if hint in (bool, int, float, str) or (isinstance(hint, type)
                                               and issubclass(hint, LearnerConfig)):
            return cls(hint)
        raise TypeError(f"a config field of type {hint} has no checks")

    def describe(self, rule: Rule | None) -> str:
        """The rule after "must", with the type: "be an int >= 1", "be one of 'mse', 'huber'"."""
        if rule is not None and not isinstance(rule, Range):
            text = "be one of " + ", ".join(repr(value) for value in rule)
        else:
            noun = {bool: "a bool (true or false)", int: "an int", float: "a finite number",
                    str: "a string"}.get(self.scalar) or f"a {self.scalar.__name__}"
            if self.many:  # of ints or floats
                noun = "a non-empty list of " + noun.removeprefix("an ").removeprefix("a ") + "s"
            text = f"be {noun}" + ("" if rule is None else f" {rule.bounds()}")
        return "be None (null) or " + text.removeprefix("be ") if self.optional else text

    def check(self, name: str, value: Any, rule: Rule | None, from_text: bool = False):
        """`value` stored as the field's type (see the module docstring), or a `FieldError`.

        `from_text`: the value came from `--set` (JSON, or the bare text where it is not
        JSON): "true"/"false" in any case are bools, a whole float (1e6) is an int.
        """
        if value is None and self.optional:
            return None
        if not self.many:
            return self._scalar(name, value, rule, from_text)
        if isinstance(value, np.ndarray):
            value = value.tolist()
        if not isinstance(value, list | tuple) or not value:
            raise FieldError(name, self.describe(rule), value)
        return tuple(self._scalar(f"{name}[{i}]", entry, rule, from_text, self.describe(rule))
                     for i, entry in enumerate(value))

    def _scalar(self, name: str, value: Any, rule: Rule | None, from_text: bool,
                described: str | None = None):
        """One value (a tuple's entry: `described` is the tuple's rule)."""
        kind = self.scalar
        described = described or self.describe(rule)
        if isinstance(value, np.generic):
            value = value.item()
        if kind is bool:
            if from_text and isinstance(value, str) and value.lower() in ("true", "false"):
                value = value.lower() == "true"
            if not isinstance(value, bool):
                raise FieldError(name, described, value)
        elif kind is int:
            if (from_text and isinstance(value, float) and math.isfinite(value)
                    and value.is_integer()):
                value = int(value)
            if isinstance(value, bool) or not isinstance(value, int):
                raise FieldError(name, described, value)
        elif kind is float:
            if (isinstance(value, bool) or not isinstance(value, int | float)
                    or not math.isfinite(value)):
                raise FieldError(name, described, value)
            value = float(value)
        elif kind is str:
            if not isinstance(value, str):
                raise FieldError(name, described, value)
        elif not isinstance(value, kind):  # a nested config
            if from_text:
                raise FieldError(name, f"be set field by field ({name}.FIELD=VALUE)", value)
            raise FieldError(name, described, type(value).__name__)
        if isinstance(rule, Range) and value not in rule:
            raise FieldError(name, str(rule), value)
        if rule is not None and not isinstance(rule, Range) and value not in rule:
            raise FieldError(name, described, value)
        return value


@functools.cache
def field_types(cls: type) -> dict[str, FieldType]:
    """Per field of the config class `cls`, its `FieldType` (from its annotations)."""
    hints = typing.get_type_hints(cls)
    return {field.name: FieldType.of(hints[field.name]) for field in dataclasses.fields(cls)}


class LearnerConfig:
    """Mixin of the learners' frozen config dataclasses."""

    algorithm: ClassVar[str]
    ADDED_FIELDS: ClassVar[dict[str, Any]] = {}
    # The algorithm a file without an "algorithm" key holds (files written before there were
    # several learners: the DQN's).
    LEGACY_ALGORITHM: ClassVar[str] = "dqn"
    # Field name -> the LearnerConfig subclass it holds (written as that config's dict).
    NESTED: ClassVar[dict[str, type]] = {}
    # Field name -> its Range or its allowed values; the fields not named have only their type.
    RULES: ClassVar[dict[str, Rule]] = {}

    def __post_init__(self):
        """Check every field's type and rule, storing each as its type (module docstring)."""
        for name, kind in field_types(type(self)).items():
            value = kind.check(name, getattr(self, name), self.RULES.get(name))
            object.__setattr__(self, name, value)

    def replace(self, **changes: Any):
        """A copy with some fields changed (marked "custom" unless `preset` is given)."""
        changes.setdefault("preset", "custom")
        return dataclasses.replace(self, **changes)

    def with_settings(self, settings: Iterable[tuple[str, Any]]):
        """A copy with the CLIs' `--set` settings (`replace`: marked "custom").

        Args:
            settings: (name, value) pairs, each value as `train.dqn.parse_setting` read it
                (its JSON, or the bare text); a nested config's field is named
                "<field>.<name>" ("receiver.gamma"). A later setting of a field wins.

        Raises:
            ValueError: one line, "--set NAME=VALUE: <why>": an unknown field, a value not of
                its field's type or outside its rule, or settings that break a check across
                fields.
        """
        return self._with_settings(list(settings), prefix="")

    def _with_settings(self, settings: list[tuple[str, Any]], prefix: str):
        """`with_settings`, the names relative to this config, `prefix` before them in the
        messages ("receiver." in a nested config)."""
        kinds = field_types(type(self))
        changes: dict[str, Any] = {}
        nested: dict[str, list[tuple[str, Any]]] = {}
        for name, value in settings:
            head, dot, rest = name.partition(".")
            where = f"--set {prefix}{name}={_shown(value)}"
            if head not in kinds:
                close = difflib.get_close_matches(head, kinds, n=1)
                hint = f"; did you mean '{prefix}{close[0]}'?" if close else ""
                raise ValueError(f"{where}: {self.algorithm} has no field {head!r}{hint}")
            if head in self.NESTED and dot:
                nested.setdefault(head, []).append((rest, value))
                continue
            if dot:
                raise ValueError(f"{where}: {prefix}{head} is a {kinds[head].scalar.__name__} "
                                 "and has no fields")
            try:
                changes[head] = kinds[head].check(head, value, self.RULES.get(head), True)
            except FieldError as error:
                raise ValueError(f"{where}: {prefix}{error.name} must {error.rule}") from None
        for head, inner in nested.items():
            changes[head] = getattr(self, head)._with_settings(inner, f"{prefix}{head}.")
        try:
            return self.replace(**changes)
        except ValueError as error:  # a check across fields
            where = " ".join(f"--set {prefix}{name}={_shown(value)}" for name, value in settings)
            raise ValueError(f"{where}: {error}") from None

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready dict of every field, and the algorithm."""
        out = {}
        for field in dataclasses.fields(self):
            value = getattr(self, field.name)
            out[field.name] = (value.to_dict() if field.name in self.NESTED
                               else list(value) if isinstance(value, tuple) else value)
        out["algorithm"] = self.algorithm
        return out

    @classmethod
    def from_dict(cls, data: dict[str, Any]):
        """The inverse of `to_dict`; another algorithm's, unknown or missing fields are an
        error, except `ADDED_FIELDS`, which older files lack."""
        data = dict(data)
        algorithm = data.pop("algorithm", cls.LEGACY_ALGORITHM)
        if algorithm != cls.algorithm:
            raise ValueError(f"not a {cls.algorithm.upper()} config: algorithm {algorithm!r}")
        names = {f.name for f in dataclasses.fields(cls)}
        data = {**cls.ADDED_FIELDS, **data}
        unknown, missing = sorted(set(data) - names), sorted(names - set(data))
        if unknown or missing:
            raise ValueError(f"not a {cls.__name__}: unknown fields {unknown}, missing "
                             f"{missing}")
        data = {name: (_nested_from_dict(cls.NESTED[name], value) if name in cls.NESTED
                       else value)
                for name, value in data.items()}
        return cls(**data)

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2, sort_keys=True)

    def diff(self, other) -> dict[str, tuple[Any, Any]]:
        """Fields (other than `preset`) whose values differ: name -> (self's, other's), a
        nested config's as "<field>.<name>"; only the algorithm where `other` is another
        learner's config."""
        if type(other) is not type(self):
            return {"algorithm": (self.algorithm, getattr(other, "algorithm", type(other)))}
        out = {}
        for field in dataclasses.fields(self):
            mine, theirs = getattr(self, field.name), getattr(other, field.name)
            if field.name in self.NESTED:
                out.update({f"{field.name}.{name}": pair
                            for name, pair in mine.diff(theirs).items()})
            elif field.name != "preset" and mine != theirs:
                out[field.name] = (mine, theirs)
        return out


def _nested_from_dict(kind: type[LearnerConfig], data: dict[str, Any]) -> LearnerConfig:
    """A nested config from its dict: of `kind`, or of the subclass of `kind` its "algorithm"
    names (the intent-choice learner's receiver is a PQN or a multi-agent PQN config)."""
    algorithm = data.get("algorithm", kind.LEGACY_ALGORITHM)
    for candidate in (kind, *kind.__subclasses__()):
        if candidate.algorithm == algorithm:
            return candidate.from_dict(data)
    return kind.from_dict(data)  # its one-line refusal of another algorithm
