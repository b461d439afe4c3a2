"""Tier (c): the controller's gyro (``body_rate``, ``gyro_*``) and ``l = 0`` against a hostile user, through
the doors other than ``cosim run --set`` (which refuses bad values from the FMUs themselves): the export, and
an SSP edited by hand.
"""

from __future__ import annotations

import zipfile
from pathlib import Path

import pytest

from cosim.cli import main


def _one_error(capsys: pytest.CaptureFixture[str], command: str) -> str:
    """The one line of stderr that is not a warning: the error, with no traceback."""
    lines = [line for line in capsys.readouterr().err.splitlines() if ": warning: " not in line]
    assert len(lines) == 1, lines
    assert lines[0].startswith(f"cosim {command}: error: ")
    return lines[0]


@pytest.mark.parametrize("fmt", ["ssp", "osp"])
@pytest.mark.parametrize(
    ("settings", "expected"),
    [
        (["controller.body_rate=gyro", "controller.gyro_noise=-1"], "controller.gyro_noise = -1.0 is not allowed"),
        (["controller.gyro_bias=0.02"], "controller.gyro_bias = 0.02 is not allowed with body_rate = plant"),
        (["plant.l=-0.1"], "plant.l = -0.1 is not allowed"),
    ],
)
def test_an_export_refuses_what_the_fmus_refuse(
    fmt: str, settings: list[str], expected: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Was: exit 0 and an export that no tool can run (the FMU refuses it at instantiation); now as cosim run."""
    out = tmp_path / ("MK.ssp" if fmt == "ssp" else "osp")
    args = [a for s in settings for a in ("--set", s)]
    assert main(["export", fmt, *args, "--out", str(out)]) == 2
    assert expected in _one_error(capsys, f"export {fmt}")
    assert not out.exists()
    assert list(tmp_path.iterdir()) == []  # nothing half-written beside it either
    # cosim run says the same of the same options
    assert main(["run", *args, "--stop-time", "0.1", "--no-plot", "--out", str(tmp_path / "run")]) == 2
    assert expected in _one_error(capsys, "run")


def test_an_export_of_the_gyro_and_l_0_is_written(tmp_path: Path) -> None:
    """The values the FMUs accept still export (l = 0, the gyro with all three parameters, -0.0)."""
    out = tmp_path / "MK.ssp"
    sets = ["plant.l=0", "controller.l=-0.0", "controller.body_rate=gyro", "controller.gyro_noise=0.05"]
    sets += ["controller.gyro_bias=-0.0", "controller.gyro_lsb=5e-324", "controller.feedback=odometry"]
    assert main(["export", "ssp", *(a for s in sets for a in ("--set", s)), "--out", str(out)]) == 0
    assert out.is_file()


def _edited(exported: Path, tmp_path: Path, old: str, new: str) -> Path:
    """The export unpacked, with its SystemStructure.ssd's only ``old`` replaced by ``new``."""
    folder = tmp_path / "unpacked"
    with zipfile.ZipFile(exported) as zf:
        zf.extractall(folder)
    ssd = folder / "SystemStructure.ssd"
    text = ssd.read_text(encoding="utf-8")
    assert text.count(old) == 1, old
    ssd.write_text(text.replace(old, new), encoding="utf-8")
    return ssd


@pytest.mark.parametrize("unit", ["m", "kg", "1/s", "deg/s"])
def test_a_parameter_value_in_another_unit_is_refused(
    unit: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Was: an ``ssv:Real`` value's unit was ignored: gyro_noise = 0.05 m ran as 0.05 rad/s, exit 0."""
    exported = tmp_path / "MK.ssp"
    sets = ["controller.feedback=odometry", "controller.body_rate=gyro", "controller.gyro_noise=0.05"]
    assert main(["export", "ssp", *(a for s in sets for a in ("--set", s)), "--out", str(exported)]) == 0
    capsys.readouterr()
    old = '<ssv:Real value="0.05" unit="rad/s"/>'
    ssd = _edited(exported, tmp_path, old, old.replace("rad/s", unit))
    out = tmp_path / "run"
    assert main(["run", str(ssd), "--stop-time", "0.1", "--no-plot", "--out", str(out)]) == 2
    line = _one_error(capsys, "run")
    assert "ssv:Parameter controller.gyro_noise" in line
    assert f"unit {unit!r} differs from the FMU's 'rad/s'" in line
    assert not out.exists() or list(out.iterdir()) == []
