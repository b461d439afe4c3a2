"""Tier (c): ``cosim export`` / ``cosim run SYSTEM.ssp`` / ``cosim doctor`` against a hostile user and machine.

Each test is a defect found by attacking the commands: the input, and the documented
outcome (one line ``cosim <cmd>: error: ...`` on stderr, exit code 2, nothing written,
nothing of the user's lost; or the run or report as it should be).
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from cosim import ssp
from cosim.cli import main


def _one_error(capsys: pytest.CaptureFixture[str], command: str) -> str:
    captured = capsys.readouterr()
    lines = captured.err.splitlines()
    errors = [line for line in lines if ": warning: " not in line]
    assert len(errors) == 1, captured.err
    assert errors[0].startswith(f"cosim {command}: error: "), errors[0]
    assert "Traceback" not in captured.err + captured.out
    return errors[0]


@pytest.fixture(scope="module")
def exported(fmus: dict[str, Path], tmp_path_factory: pytest.TempPathFactory) -> Path:
    """An export of the default configuration (read only)."""
    out = tmp_path_factory.mktemp("export") / "MK.ssp"
    assert main(["export", "ssp", "--out", str(out)]) == 0
    return out


@pytest.fixture
def unpacked(exported: Path, tmp_path: Path) -> Path:
    """The export unpacked into a folder of this test's own."""
    folder = tmp_path / "unpacked"
    with zipfile.ZipFile(exported) as zf:
        zf.extractall(folder)
    return folder


def _edit_ssd(folder: Path, old: str, new: str) -> None:
    ssd = folder / ssp.SSD_NAME
    text = ssd.read_text()
    assert old in text
    ssd.write_text(text.replace(old, new, 1))


def _run(system: Path | str, out: Path, *args: str) -> int:
    return main(["run", str(system), "--out", str(out), "--no-plot", "--stop-time", "0.1", *args])


def _repacked(folder: Path, archive: Path, extra: dict[str, bytes] | None = None) -> Path:
    with zipfile.ZipFile(archive, "w") as zf:
        for path in sorted(folder.rglob("*")):
            if path.is_file():
                zf.write(path, path.relative_to(folder).as_posix())
        for name, data in (extra or {}).items():
            zf.writestr(name, data)
    return archive


# -- cosim run SYSTEM: the SSD ----------------------------------------------------------------------


def test_an_entity_reference_in_the_ssd_is_one_line_not_a_traceback(
    unpacked: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # an external entity (XXE) used in text: lxml leaves it unresolved, and its schema validator
    # then failed with "Internal error in XML Schema validation" (a traceback)
    _edit_ssd(
        unpacked,
        "<ssd:SystemStructureDescription",
        '<!DOCTYPE x [<!ENTITY e SYSTEM "file:///etc/passwd">]>\n<ssd:SystemStructureDescription',
    )
    _edit_ssd(unpacked, "<ssd:Elements>", "<ssd:Elements>&e;")
    assert _run(unpacked, tmp_path / "out") == 2
    line = _one_error(capsys, "run")
    assert "DOCTYPE" in line
    assert "root:" not in line  # nothing of /etc/passwd
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("kind", ["fifo", "char device"])
def test_a_system_that_is_no_regular_file_is_refused_at_once(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], kind: str
) -> None:
    # a FIFO blocked cosim run for ever in zipfile.is_zipfile, deaf to SIGTERM (the handler only sets a flag)
    if kind == "fifo":
        system = tmp_path / "system.ssp"
        os.mkfifo(system)
    else:
        system = Path("/dev/zero")
    proc = subprocess.run(
        [sys.executable, "-m", "cosim.cli", "run", str(system), "--out", str(tmp_path / "out"), "--no-plot"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.count("\n") == 1, proc.stderr
    assert "is not a regular file" in proc.stderr
    assert not (tmp_path / "out").exists()


def test_a_parameter_set_outside_the_archive_is_not_read(
    unpacked: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # an archive's ssd:ParameterBinding source="../../x.ssv" (or absolute) read a file of the machine's
    outside = tmp_path / "outside.ssv"
    inside = (unpacked / ssp.SSD_NAME).read_text()
    start = inside.index("<ssv:ParameterSet")
    end = inside.index("</ssv:ParameterSet>") + len("</ssv:ParameterSet>")
    outside.write_text(
        "<?xml version='1.0' encoding='UTF-8'?>\n"
        + inside[start:end].replace("<ssv:ParameterSet", f'<ssv:ParameterSet xmlns:ssv="{ssp.SSV}"', 1)
    )
    for source in (str(outside), "../" * 12 + str(outside).lstrip("/")):
        folder = tmp_path / "edited"
        shutil.rmtree(folder, ignore_errors=True)
        shutil.copytree(unpacked, folder)
        text = (folder / ssp.SSD_NAME).read_text()
        text = text[: text.index("<ssd:ParameterValues>")] + text[text.index("</ssd:ParameterValues>") + 22 :]
        (folder / ssp.SSD_NAME).write_text(
            text.replace("<ssd:ParameterBinding>", f'<ssd:ParameterBinding source="{source}">')
        )
        assert _run(folder, tmp_path / "out-folder") == 0  # an unpacked SSD of one's own may point anywhere
        shutil.rmtree(tmp_path / "out-folder")
        archive = _repacked(folder, tmp_path / "edited.ssp")
        assert _run(archive, tmp_path / "out") == 2
        line = _one_error(capsys, "run")
        assert f"ssd:ParameterBinding of controller: source {source!r} is not in the archive" in line
        assert not (tmp_path / "out").exists()


def test_an_ssd_that_claims_gigabytes_is_refused_before_it_is_read(
    exported: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # a 1 GiB SystemStructure.ssd (a few MB compressed) was read whole into memory (2.1 GB resident)
    bomb = tmp_path / "bomb.ssp"
    with zipfile.ZipFile(exported) as src, zipfile.ZipFile(bomb, "w", zipfile.ZIP_DEFLATED) as dst:
        for info in src.infolist():
            if info.filename != ssp.SSD_NAME:
                dst.writestr(info, src.read(info))
                continue
            with dst.open(ssp.SSD_NAME, "w", force_zip64=True) as f:
                f.write(src.read(info))
                for _ in range(8):
                    f.write(b" " * (1 << 24))  # 128 MiB in all: enough to be over the limit, quick to write
    assert _run(bomb, tmp_path / "out") == 2
    line = _one_error(capsys, "run")
    assert (
        f"{bomb}: SystemStructure.ssd is {8 * (1 << 24) + len(zipfile.ZipFile(exported).read(ssp.SSD_NAME)):,} bytes"
        in line
    )
    assert not (tmp_path / "out").exists()


def test_a_component_declared_twice_is_refused(
    unpacked: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # the second ssd:Component "plant" silently replaced the first
    _edit_ssd(
        unpacked,
        "<ssd:Elements>",
        '<ssd:Elements><ssd:Component name="plant" source="resources/MKRobotPlant.fmu"/>',
    )
    assert _run(unpacked, tmp_path / "out") == 2
    assert "ssd:Component 'plant' is declared twice" in _one_error(capsys, "run")


def test_a_parameter_bound_twice_in_one_set_is_refused(
    unpacked: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # two ssv:Parameter elements of one name in one set: the second silently won
    _edit_ssd(
        unpacked,
        '<ssv:Parameter name="Ts">',
        '<ssv:Parameter name="mc"><ssv:Real value="7"/></ssv:Parameter>'
        '<ssv:Parameter name="mc"><ssv:Real value="8"/></ssv:Parameter><ssv:Parameter name="Ts">',
    )
    assert _run(unpacked, tmp_path / "out") == 2
    assert "ssv:Parameter controller.mc is given twice" in _one_error(capsys, "run")


@pytest.mark.parametrize(
    ("old", "new", "words"),
    [
        ('baseStep="0.01"', 'baseStep="0_01"', "mk:CoSimulation baseStep = '0_01' is not a number"),
        ('baseStep="0.01"', 'baseStep="\u0661"', "mk:CoSimulation baseStep = '\u0661' is not a number"),
        ('baseStep="0.01"', 'baseStep="INF"', "mk:CoSimulation baseStep = inf"),
        ('exchange="gauss-seidel"', 'exchange="bogus"', "mk:CoSimulation exchange = 'bogus'"),
    ],
    ids=["underscore", "arabic digit", "inf", "exchange"],
)
def test_a_bad_value_in_our_annotation_is_named_and_never_misread(
    unpacked: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], old: str, new: str, words: str
) -> None:
    # baseStep="0_01" was read by Python's float as 1.0 s; inf and a bad exchange were said as "dt", "exchange"
    _edit_ssd(unpacked, old, new)
    assert _run(unpacked, tmp_path / "out") == 2
    line = _one_error(capsys, "run")
    assert words in line, line
    assert not (tmp_path / "out").exists()


def test_a_nan_binding_is_named_like_any_other_bad_value(
    unpacked: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # NaN != NaN: the error lost the ssv:Parameter that bound it (INF named it)
    _edit_ssd(
        unpacked,
        '<ssv:Parameter name="Ts">',
        '<ssv:Parameter name="mc"><ssv:Real value="NaN"/></ssv:Parameter><ssv:Parameter name="Ts">',
    )
    assert _run(unpacked, tmp_path / "out") == 2
    assert "ssv:Parameter controller.mc: controller.mc = nan is not allowed" in _one_error(capsys, "run")


@pytest.mark.parametrize("kind", ["folder", "fifo"])
def test_an_fmu_that_is_no_file_is_said_to_be_so(
    unpacked: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], kind: str
) -> None:
    # "does not exist" of a folder or FIFO that is there
    fmu = unpacked / "resources" / "MKRobotPlant.fmu"
    fmu.unlink()
    fmu.mkdir() if kind == "folder" else os.mkfifo(fmu)
    assert _run(unpacked, tmp_path / "out") == 2
    line = _one_error(capsys, "run")
    assert "source 'resources/MKRobotPlant.fmu' is not a file" in line, line
