"""What another co-simulation tool cannot do with a configuration: the warnings of ``cosim export``."""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["Limitation", "xs_number"]


def xs_number(value: float | int) -> str:
    """``value`` as ``xs:int`` or ``xs:double`` text that reads back to the same number (``NaN``, ``INF``, ``-INF``)."""
    if isinstance(value, int):
        return str(value)
    if value != value:
        return "NaN"
    if value in (float("inf"), float("-inf")):
        return "INF" if value > 0 else "-INF"
    return repr(float(value))


@dataclass(frozen=True)
class Limitation:
    """One thing the target tool will do differently from ``cosim run`` with the same configuration.

    ``text`` is one line naming what will differ; ``refuse`` is True when it changes
    what the results mean (the export then needs ``--force``).
    """

    text: str
    refuse: bool = False
