"""`DictConfig`: the JSON round trip of the frozen config dataclasses that checkpoints record."""

from __future__ import annotations

import dataclasses
from typing import Any, TypeVar

C = TypeVar("C", bound="DictConfig")


class DictConfig:
    """Mixin for a dataclass config: ``to_dict`` (tuples become lists) and ``from_dict`` (lists
    back to tuples where the field's default is a tuple; an unknown key is an error, the mark
    of a checkpoint written by an incompatible version)."""

    def to_dict(self) -> dict[str, Any]:
        """JSON-friendly dict (tuples become lists)."""
        return {
            k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(self).items()
        }

    @classmethod
    def from_dict(cls: type[C], data: dict[str, Any]) -> C:
        """Inverse of `to_dict`; unknown keys raise ValueError."""
        fields = {f.name: f for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - set(fields))
        if unknown:
            raise ValueError(f"unknown {cls.__name__} fields {unknown}")
        return cls(
            **{
                k: tuple(v) if isinstance(fields[k].default, tuple) and isinstance(v, list) else v
                for k, v in data.items()
            }
        )
