"""mk-cosim: co-simulation of the MK mobile robot and its sampled controller (FMI 2.0).

The public API, importable from the package::

    from cosim import RunConfig, run
    result = run(RunConfig(dt=0.01))

The names are loaded on first use (PEP 562), so ``import cosim`` and the
command line stay cheap: ``cosim --help`` imports neither numpy nor fmpy.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from ._version import __version__

#: Public name to the module that defines it.
_EXPORTS = {
    "run": "experiment",
    "RunResult": "experiment",
    "RunConfig": "config",
    "EXCHANGES": "config",
    "ConfigError": "errors",
    "FmuError": "fmu",
    "BuildError": "build",
    "ensure_fmus": "build",
    "Interrupted": "master",
    "SimulationResult": "master",
    "simulate": "master",
    "Component": "system",
    "Connection": "system",
    "StepParameter": "system",
    "System": "system",
    "MK": "mk_system",
}

__all__ = [
    "EXCHANGES",
    "MK",
    "BuildError",
    "Component",
    "ConfigError",
    "Connection",
    "FmuError",
    "Interrupted",
    "RunConfig",
    "RunResult",
    "SimulationResult",
    "StepParameter",
    "System",
    "__version__",
    "ensure_fmus",
    "run",
    "simulate",
]
assert sorted(__all__) == sorted(["__version__", *_EXPORTS])  # one list, kept literal for the linters

if TYPE_CHECKING:
    from .build import BuildError, ensure_fmus
    from .config import EXCHANGES, RunConfig
    from .errors import ConfigError
    from .experiment import RunResult, run
    from .fmu import FmuError
    from .master import Interrupted, SimulationResult, simulate
    from .mk_system import MK
    from .system import Component, Connection, StepParameter, System


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'cosim' has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{module}", __name__), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(__all__)
