"""What every learner's config shares: a frozen dataclass that names its algorithm and
round-trips through a JSON-ready dict (config.json, checkpoints).

A learner's config subclasses `LearnerConfig` as a frozen dataclass and sets `algorithm`
(and `ADDED_FIELDS`, the fields added after its first files were written, with the values
those runs had; `NESTED`, the fields that hold another learner's config, such as the
intent-choice learner's receiver).
"""

from __future__ import annotations

import dataclasses
import json
from typing import Any, ClassVar


class LearnerConfig:
    """Mixin of the learners' frozen config dataclasses."""

    algorithm: ClassVar[str]
    ADDED_FIELDS: ClassVar[dict[str, Any]] = {}
    # The algorithm a file without an "algorithm" key holds (files written before there were
    # several learners: the DQN's).
    LEGACY_ALGORITHM: ClassVar[str] = "dqn"
    # Field name -> the LearnerConfig subclass it holds (written as that config's dict).
    NESTED: ClassVar[dict[str, type]] = {}

    def replace(self, **changes: Any):
        """A copy with some fields changed (marked "custom" unless `preset` is given)."""
        changes.setdefault("preset", "custom")
        return dataclasses.replace(self, **changes)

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
        # Lists in the file are the configs' tuples (hashable: part of the compiled key).
        data = {name: (cls.NESTED[name].from_dict(value) if name in cls.NESTED
                       else tuple(value) if isinstance(value, list) else value)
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
