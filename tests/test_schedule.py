"""Tier (a) for the master: its schedule, exchange and recorder without FMUs.

The fake instances implement the small part of :class:`cosim.fmu.FmuInstance`
that :func:`cosim.master.simulate` uses (``names``, ``real_port``, ``stepper``,
``get_integers``); their steps are scripted, so each test says exactly what an
instance publishes and checks what the master did with it.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

from cosim.master import Connection, simulate


class FakePort:
    """``get``/``set`` of some Real variables of a :class:`FakeInstance`."""

    def __init__(self, values: dict[str, float], names: Sequence[str]) -> None:
        self._values, self._names = values, list(names)

    def get(self) -> list[float]:
        return [self._values[n] for n in self._names]

    def set(self, values: Sequence[float]) -> None:
        self._values.update(zip(self._names, values, strict=True))


class FakeInstance:
    """An instance whose step is ``on_step(values, t, h)``, which updates ``values`` (all Reals by name)."""

    def __init__(
        self,
        outputs: dict[str, float],
        inputs: dict[str, float],
        on_step: Callable[[dict[str, float], float, float], None] | None = None,
        integers: dict[str, int] | None = None,
    ) -> None:
        self.values = {**outputs, **inputs}
        self._causality = {**dict.fromkeys(outputs, "output"), **dict.fromkeys(inputs, "input")}
        self._on_step = on_step
        self.integers = dict(integers or {})
        self.calls: list[tuple[float, float, dict[str, float]]] = []  # (t, h, inputs when stepped)

    def names(self, causality: str, type_: str = "Real") -> list[str]:
        if type_ == "Integer":
            return list(self.integers) if causality == "output" else []
        return [n for n, c in self._causality.items() if c == causality]

    def real_port(self, names: Sequence[str]) -> FakePort:
        return FakePort(self.values, names)

    def get_integers(self, names: Sequence[str]) -> list[int]:
        return [self.integers[n] for n in names]

    def stepper(self) -> Callable[[float, float], None]:
        def do_step(t: float, h: float) -> None:
            self.calls.append((t, h, {n: self.values[n] for n in self.names("input")}))
            if self._on_step is not None:
                self._on_step(self.values, t, h)

        return do_step


def _run(instances: dict[str, Any], connections: Sequence[Connection] = (), **kwargs: Any) -> Any:
    kwargs.setdefault("order", list(instances))
    return simulate(instances, connections, **kwargs)  # type: ignore[arg-type]


# -- errors name the instance they came from ---------------------------------------------------------------


def test_a_step_that_does_not_advance_blames_the_instance_that_asked_for_it() -> None:
    """The controller asks to end its second step where it already is; the plant did nothing wrong."""
    plant = FakeInstance({"x": 0.0}, {"u": 0.0})
    controller = FakeInstance({"u": 0.0, "t_next": 0.1}, {"x": 0.0})  # never moves t_next on
    result = _run(
        {"plant": plant, "controller": controller},
        [Connection("plant.x", "controller.x"), Connection("controller.u", "plant.u")],
        dt=0.1,
        n_steps=4,
        step_counts={"plant": 1, "controller": 1},
        order=["controller", "plant"],
    )
    assert result.status == "failed"
    assert result.message == "controller: asks for its next step to end at t = 0.1 s, not after t = 0.1 s"
    assert result.failed_instance == "controller"
    assert [t for t, _, _ in controller.calls] == [0.0]  # it stepped once, to 0.1
