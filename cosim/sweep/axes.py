"""PROVISIONAL (replaced by the report branch)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class Axis:
    name: str
    values: tuple[Any, ...]
    log: bool = False
    kind: str = "grid"
