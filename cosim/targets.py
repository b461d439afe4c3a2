"""What another co-simulation tool cannot do with a configuration: the warnings of ``cosim export``."""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["Limitation"]


@dataclass(frozen=True)
class Limitation:
    """One thing the target tool will do differently from ``cosim run`` with the same configuration.

    ``text`` is one line naming what will differ; ``refuse`` is True when it changes
    what the results mean (the export then needs ``--force``).
    """

    text: str
    refuse: bool = False
