"""Tier (c): ``cosim export`` / ``cosim run SYSTEM.ssp`` / ``cosim doctor`` against a hostile user and machine.

Each test is a defect found by attacking the commands: the input, and the documented
outcome (one line ``cosim <cmd>: error: ...`` on stderr, exit code 2, nothing written,
nothing of the user's lost; or the run or report as it should be).
"""

from __future__ import annotations

import os
import shutil
import signal
import stat
import subprocess
import sys
import time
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
    # (fixed on main meanwhile, for an unpacked SSD's folder too: this is the archive's case, absolute and ..)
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
        archive = _repacked(folder, tmp_path / "edited.ssp")
        assert _run(archive, tmp_path / "out") == 2
        line = _one_error(capsys, "run")
        assert f"ssd:ParameterBinding of controller: source {source!r} is outside the SSP's folder" in line, line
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


# -- cosim export: --out and --force ----------------------------------------------------------------


def _export(fmt: str, out: Path | str, *args: str) -> int:
    return main(["export", fmt, "--out", str(out), *args])


@pytest.mark.parametrize("fmt", ["ssp", "osp"])
@pytest.mark.parametrize("blank", [" ", "\t", " \u00a0"])
def test_a_blank_out_is_refused(
    fmus: dict[str, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str],
    fmt: str, blank: str,
) -> None:  # fmt: skip
    # --out ' ' wrote a file (or folder) named ' ': a variable quoted with a space, not a name
    monkeypatch.chdir(tmp_path)
    assert _export(fmt, blank) == 2
    assert f"--out {blank!r} is blank" in _one_error(capsys, f"export {fmt}")
    assert list(tmp_path.iterdir()) == []


def test_an_ssp_out_ending_in_a_slash_is_refused(
    fmus: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # --out new/ (a folder, by the slash) wrote a file named new
    assert _export("ssp", f"{tmp_path}/new/") == 2
    assert "ends in '/'" in _one_error(capsys, "export ssp")
    assert list(tmp_path.iterdir()) == []


def _user_files(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.mark.parametrize("fmt", ["ssp", "osp"])
def test_force_never_replaces_a_users_file(
    fmus: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str], fmt: str
) -> None:
    # --force deleted any file given as --out: osp put a folder in its place, ssp an archive
    user = tmp_path / "results.csv"
    user.write_text("time,x\n0,1\n")
    assert _export(fmt, user, "--force") == 2
    line = _one_error(capsys, f"export {fmt}")
    assert "not replaced, even with --force" in line, line
    assert user.read_text() == "time,x\n0,1\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["results.csv"]


def test_force_replaces_a_previous_ssp_export_and_an_empty_file(fmus: dict[str, Path], tmp_path: Path) -> None:
    out = tmp_path / "MK.ssp"
    assert _export("ssp", out) == 0
    assert _export("ssp", out, "--force", "--dt", "0.02") == 0
    assert b'baseStep="0.02"' in zipfile.ZipFile(out).read(ssp.SSD_NAME)
    empty = tmp_path / "empty.ssp"
    empty.touch()
    assert _export("ssp", empty, "--force") == 0
    assert zipfile.is_zipfile(empty)


def test_force_never_replaces_a_folder_with_a_users_file_beside_the_export(
    fmus: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # an export folder that the user has since put results into: --force deleted them with it
    out = tmp_path / "MK-osp"
    assert _export("osp", out) == 0
    (out / "libcosim-results.csv").write_text("time,x\n")
    before = _user_files(out)
    assert _export("osp", out, "--force", "--dt", "0.02") == 2
    line = _one_error(capsys, "export osp")
    assert "libcosim-results.csv" in line, line
    assert "not replaced, even with --force" in line, line
    assert _user_files(out) == before
    # an export as it was written is replaced
    (out / "libcosim-results.csv").unlink()
    assert _export("osp", out, "--force", "--dt", "0.02") == 0
    assert "<BaseStepSize>0.02</BaseStepSize>" in (out / "OspSystemStructure.xml").read_text()


@pytest.mark.parametrize("fmt", ["ssp", "osp"])
@pytest.mark.parametrize("target", ["user file", "user folder", "missing"])
def test_force_on_a_symlink_never_replaces_what_is_not_an_export(
    fmus: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str], fmt: str, target: str
) -> None:
    # osp --force replaced a link to a user's folder (which its refusal of a user's folder did not see through),
    # both replaced a link to a user's file and a dangling link
    pointed = tmp_path / "pointed"
    if target == "user file":
        pointed.write_text("mine\n")
    elif target == "user folder":
        pointed.mkdir()
        (pointed / "notes.txt").write_text("mine\n")
    link = tmp_path / "link"
    link.symlink_to(pointed)
    before = _user_files(tmp_path)
    assert _export(fmt, link, "--force") == 2
    _one_error(capsys, f"export {fmt}")
    assert link.is_symlink()
    assert os.readlink(link) == str(pointed)
    assert _user_files(tmp_path) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == (["link"] if target == "missing" else ["link", "pointed"])


@pytest.mark.parametrize("fmt", ["ssp", "osp"])
def test_force_through_a_symlink_to_an_export_replaces_the_export_and_keeps_the_link(
    fmus: dict[str, Path], tmp_path: Path, fmt: str
) -> None:
    real = tmp_path / ("v1.ssp" if fmt == "ssp" else "v1")
    assert _export(fmt, real) == 0
    link = tmp_path / "latest"
    link.symlink_to(real.name)
    assert _export(fmt, link, "--force", "--dt", "0.02") == 0
    assert link.is_symlink()
    assert os.readlink(link) == real.name
    if fmt == "ssp":
        assert b'baseStep="0.02"' in zipfile.ZipFile(real).read(ssp.SSD_NAME)
    else:
        assert "<BaseStepSize>0.02</BaseStepSize>" in (real / "OspSystemStructure.xml").read_text()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["latest", real.name]


@pytest.mark.parametrize("fmt", ["ssp", "osp"])
def test_a_full_disk_names_the_file_being_written(
    fmus: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str], fmt: str
) -> None:
    # osp said "No space left on device (.../fmu/MKRobotPlant.fmu)": the FMU it was reading, not the one it wrote
    mnt = tmp_path / "small"
    mnt.mkdir()
    proc = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=200k", "tmpfs", str(mnt)], capture_output=True)
    if proc.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {proc.stderr.decode().strip() or proc.returncode}")
    try:
        out = mnt / ("MK.ssp" if fmt == "ssp" else "MK-osp")
        assert _export(fmt, out) == 2
        line = _one_error(capsys, f"export {fmt}")
        assert "No space left on device" in line
        assert f"({out}" in line, line
        assert list(mnt.iterdir()) == []
    finally:
        subprocess.run(["umount", str(mnt)], check=True)


# -- cosim export: stop signals ------------------------------------------------------------------------


@pytest.mark.parametrize("fmt", ["ssp", "osp"])
def test_a_signal_during_the_fmu_build_is_128_plus_it_and_nothing_written(
    fmus: dict[str, Path], tmp_path: Path, fmt: str
) -> None:
    # Ctrl-C while the FMUs were built for the export: a traceback (BuildInterrupted), exit code 1
    fmu_dir = tmp_path / "fmu"
    out = tmp_path / "out"
    proc = subprocess.Popen(
        [sys.executable, "-m", "cosim.cli", "export", fmt, "--exchange", "jacobi", "--out", str(out)],
        env={**os.environ, "MK_COSIM_FMU_DIR": str(fmu_dir)},
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    deadline = time.monotonic() + 60
    while not fmu_dir.exists():  # made just before the build starts
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline
        time.sleep(0.005)
    time.sleep(0.2)
    proc.send_signal(signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=120)
    errors = [line for line in stderr.splitlines() if ": warning: " not in line]
    assert proc.returncode == 130, stderr
    assert errors == [f"cosim export {fmt}: interrupted by signal 2 (during the FMU build); nothing written"], stderr
    assert stdout == ""
    assert not out.exists()
    assert [p.name for p in tmp_path.iterdir()] == ["fmu"]


@pytest.mark.parametrize("fmt", ["ssp", "osp"])
def test_a_signal_after_the_build_is_128_plus_it_and_nothing_written(
    fmus: dict[str, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str],
    fmt: str,
) -> None:  # fmt: skip
    # a signal during the write: the export was written all the same ("wrote ..."), exit code 130
    import cosim.build

    def built() -> dict[str, Path]:
        os.kill(os.getpid(), signal.SIGTERM)  # main()'s handler only records it
        return fmus

    monkeypatch.setattr(cosim.build, "ensure_fmus", built)
    out = tmp_path / "out"
    assert main(["export", fmt, "--exchange", "jacobi", "--out", str(out)]) == 128 + signal.SIGTERM
    captured = capsys.readouterr()
    assert captured.out == ""
    assert captured.err.splitlines()[-1] == f"cosim export {fmt}: interrupted by signal 15; nothing written"
    assert list(tmp_path.iterdir()) == []


# -- cosim doctor -----------------------------------------------------------------------------------


def _doctor(*args: str, **kw: object) -> subprocess.CompletedProcess[str]:
    return subprocess.run(  # type: ignore[call-overload, no-any-return]
        [sys.executable, "-m", "cosim.cli", "doctor", *args], capture_output=True, text=True, timeout=600, **kw
    )


def test_doctor_with_stdout_closed_is_one_line_not_a_traceback(fmus: dict[str, Path]) -> None:
    # sys.stdout is None when the process starts with descriptor 1 closed: AttributeError, a traceback
    proc = subprocess.run(
        [sys.executable, "-m", "cosim.cli", "doctor"], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
        timeout=600, preexec_fn=lambda: os.close(1),
    )  # fmt: skip
    assert proc.returncode == 1, proc.stderr
    assert proc.stderr == "cosim doctor: error: cannot write the report: stdout is closed\n"


def _elf_header(elf_class: int, machine: int) -> bytes:
    """The first 64 bytes of a little-endian ELF shared object (ET_DYN) of ``elf_class`` (1: 32-bit, 2: 64-bit)."""
    ident = b"\x7fELF" + bytes([elf_class, 1, 1]) + bytes(9)
    return ident + (3).to_bytes(2, "little") + machine.to_bytes(2, "little") + bytes(44)


@pytest.mark.parametrize(
    ("content", "words"),
    [
        (b"not a library\n", "not an ELF shared library"),
        (_elf_header(1, 3), "a 32-bit library"),  # i386
        (_elf_header(2, 183), "for another machine (ELF machine 183"),  # aarch64
    ],
    ids=["text", "32-bit", "other machine"],
)
def test_doctor_says_a_libpython_that_is_no_library_for_this_machine_fails(
    fmus: dict[str, Path], tmp_path: Path, content: bytes, words: str
) -> None:
    # "shared libpython: .../libpython3.11.so: ok" for a text file or a library this machine cannot load
    if os.uname().machine != "x86_64":
        pytest.skip("the machine numbers of the fakes are chosen for x86-64")
    lib = tmp_path / "libpython3.11.so.1.0"
    lib.write_bytes(content)
    proc = _doctor("--libpython", str(lib))
    assert proc.returncode == 1, proc.stderr
    assert "Traceback" not in proc.stderr
    (line,) = [line for line in proc.stdout.splitlines() if "shared libpython:" in line]
    assert line.startswith(f"  shared libpython: {lib}: FAILED: "), line
    assert words in line, line
    assert "embedded interpreter and FMU instantiation: FAILED: not checked" in proc.stdout


def test_only_the_files_the_ssd_names_are_extracted(
    exported: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # every entry was extracted: a 64 MiB entry that nothing names (64 KiB compressed; a real bomb claims
    # gigabytes) filled the temporary folder, and the run failed
    bomb = tmp_path / "junk.ssp"
    shutil.copyfile(exported, bomb)
    with zipfile.ZipFile(bomb, "a", zipfile.ZIP_DEFLATED) as zf, zf.open("resources/junk.bin", "w") as f:
        for _ in range(64):
            f.write(bytes(1 << 20))
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    proc = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=24m", "tmpfs", str(tmp)], capture_output=True)
    if proc.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {proc.stderr.decode().strip() or proc.returncode}")
    try:
        done = subprocess.run(
            [sys.executable, "-m", "cosim.cli", "run", str(bomb), "--out", str(tmp_path / "out"), "--no-plot",
             "--stop-time", "0.1"],
            capture_output=True, text=True, timeout=600, env={**os.environ, "TMPDIR": str(tmp)},
        )  # fmt: skip
        assert done.returncode == 0, done.stderr
        assert list(tmp.iterdir()) == []  # and nothing left behind
    finally:
        subprocess.run(["umount", str(tmp)], check=True)
    assert (tmp_path / "out" / "metrics.json").is_file()


@pytest.mark.parametrize("fmt", ["ssp", "osp"])
def test_a_name_at_the_file_name_limit_is_written(fmus: dict[str, Path], tmp_path: Path, fmt: str) -> None:
    # the hidden temporary sibling (".NAME.xxxxxxxx.tmp") was longer than the name: ENAMETOOLONG for a legal name
    out = tmp_path / ("a" * 251 + ".ssp" if fmt == "ssp" else "a" * 255)
    assert _export(fmt, out) == 0
    assert [p.name for p in tmp_path.iterdir()] == [out.name]


@pytest.mark.parametrize(
    ("old", "new", "args", "words"),
    [
        ('stopTime="32.0"', 'stopTime="NaN"', (), "ssd:DefaultExperiment stopTime = nan is not allowed"),
        ('stopTime="32.0"', 'stopTime="-1"', (), "ssd:DefaultExperiment stopTime = -1.0 is not allowed"),
        ('stopTime="32.0"', 'stopTime="1e300"', (), "ssd:DefaultExperiment stopTime: stop time = 1e+300 s"),
        ('step="0.01" stepParameter', 'step="0.02" stepParameter', ("--dt", "0.03"), "mk:Component 'controller' step"),
    ],
    ids=["nan", "negative", "too long", "step and --dt"],
)
def test_a_setting_of_the_ssd_that_the_run_refuses_is_named(
    unpacked: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], old: str, new: str, args: tuple[str, ...],
    words: str,
) -> None:  # fmt: skip
    # "stop time = nan is not allowed": the user gave no stop time; the SSD's element was not named
    _edit_ssd(unpacked, old, new)
    if "step=" in new:
        _edit_ssd(unpacked, '<ssv:Real value="0.01"', '<ssv:Real value="0.02"')
    code = main(["run", str(unpacked), "--out", str(tmp_path / "out"), "--no-plot", *args])
    assert code == 2
    line = _one_error(capsys, "run")
    assert f"{unpacked}/{ssp.SSD_NAME}: " in line, line
    assert words in line, line


@pytest.mark.skipif(shutil.which("cc") is None and shutil.which("gcc") is None, reason="needs a C compiler")
def test_doctor_with_a_full_temporary_folder_says_failed_not_a_traceback(fmus: dict[str, Path], tmp_path: Path) -> None:
    # the check program compiled into a 64 KiB TMPDIR, then extracting an FMU there was a traceback (ENOSPC)
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    proc = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=64k", "tmpfs", str(tmp)], capture_output=True)
    if proc.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {proc.stderr.decode().strip() or proc.returncode}")
    try:
        done = _doctor(env={**os.environ, "TMPDIR": str(tmp)})
        assert list(tmp.iterdir()) == []
    finally:
        subprocess.run(["umount", str(tmp)], check=True)
    assert done.returncode == 1, done.stderr
    assert "Traceback" not in done.stderr
    failed = [line for line in done.stdout.splitlines() if ": FAILED: " in line]
    assert failed, done.stdout
    assert any("cannot extract MKRobotPlant.fmu into" in line for line in failed), failed
    assert "No space left on device" in done.stdout


def test_the_help_says_what_system_out_and_force_take(capsys: pytest.CaptureFixture[str]) -> None:
    # run's SYSTEM did not say that a folder holding the SSD runs, nor that the options override it;
    # export's --out gave no default; --force did not say what it never replaces
    with pytest.raises(SystemExit):
        main(["run", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "or the folder that holds one" in text
    assert "the options given override" in text
    with pytest.raises(SystemExit):
        main(["export", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "default MK.ssp" in text
    assert "default MK-osp" in text
    assert "never another file or folder" in text


@pytest.mark.parametrize("fmt", ["ssp", "osp"])
def test_force_never_replaces_a_fifo_or_device(
    fmus: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str], fmt: str
) -> None:
    # --force renamed a special file away and put the export in its place: as root, --out /dev/null --force
    # replaced the machine's /dev/null (not tried here: a FIFO stands for it)
    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    assert _export(fmt, fifo, "--force") == 2
    assert "not replaced, even with --force" in _one_error(capsys, f"export {fmt}")
    assert [p.name for p in tmp_path.iterdir()] == ["pipe"]
    assert fifo.is_fifo()


def test_a_relative_file_uri_is_not_read_from_the_current_folder(
    unpacked: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    # source="file:resources/MKRobotPlant.fmu" was resolved against the current folder, not the SSD's:
    # run from another unpacked SSP, it silently took that one's FMU
    _edit_ssd(unpacked, 'source="resources/MKRobotPlant.fmu"', 'source="file:resources/MKRobotPlant.fmu"')
    elsewhere = tmp_path / "elsewhere"
    shutil.copytree(unpacked, elsewhere)
    monkeypatch.chdir(elsewhere)
    assert _run(unpacked, tmp_path / "out") == 2
    line = _one_error(capsys, "run")
    assert "source 'file:resources/MKRobotPlant.fmu' is a relative file: URI" in line, line


def _encrypted_flag(archive: Path, member: str) -> None:
    """Mark ``member`` of ``archive`` as encrypted (bit 0 of its flags), in both of its headers."""
    data = bytearray(archive.read_bytes())
    with zipfile.ZipFile(archive) as zf:
        data[zf.getinfo(member).header_offset + 6] |= 1
    at = 0
    while (at := data.find(b"PK\x01\x02", at)) >= 0:  # the central directory's entries
        length = int.from_bytes(data[at + 28 : at + 30], "little")
        if data[at + 46 : at + 46 + length] == member.encode():
            data[at + 8] |= 1
        at += 4
    archive.write_bytes(data)


@pytest.mark.parametrize("member", [ssp.SSD_NAME, "resources/MKRobotPlant.fmu"])
def test_an_encrypted_entry_is_one_line(
    exported: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], member: str
) -> None:
    # zipfile's RuntimeError ("is encrypted, password required") was a traceback
    archive = tmp_path / "encrypted.ssp"
    shutil.copyfile(exported, archive)
    _encrypted_flag(archive, member)
    assert _run(archive, tmp_path / "out") == 2
    line = _one_error(capsys, "run")
    assert f"{archive}: entry {member!r} is encrypted" in line, line
    assert not (tmp_path / "out").exists()


def test_an_fmu_with_an_encrypted_entry_is_refused_before_it_is_read(fmus: dict[str, Path], tmp_path: Path) -> None:
    # fmpy's read of an encrypted modelDescription.xml raised zipfile's RuntimeError, which only cosim run SYSTEM
    # turned into a line ("not a readable FMU (RuntimeError: ...)"); the library and a sweep's --fmu got it raw
    from cosim.errors import ConfigError
    from cosim.fmu import ExtractedFmu

    fmu = tmp_path / "encrypted.fmu"
    shutil.copyfile(fmus["plant"], fmu)
    _encrypted_flag(fmu, "modelDescription.xml")
    with pytest.raises(ConfigError, match=r"entry 'modelDescription\.xml' is encrypted"):
        ExtractedFmu(fmu, tmp_path / "extracted")
    assert not (tmp_path / "extracted").exists()


@pytest.mark.parametrize("args", [["--libpython", "/a", "--libpython", "/b"], ["--json", "--json"]])
def test_doctor_option_given_twice_is_an_error(capsys: pytest.CaptureFixture[str], args: list[str]) -> None:
    # the last --libpython silently won, as no option of run or export does
    with pytest.raises(SystemExit) as exit_:
        main(["doctor", *args])
    assert exit_.value.code == 2
    assert f"{args[0]} is given twice" in _one_error(capsys, "doctor")


def test_osp_out_a_mount_point_is_refused_in_words(
    fmus: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # an (empty) mount point with --force: "Device or resource busy (mnt)" from the rename that replaces a folder
    mnt = tmp_path / "mnt"
    mnt.mkdir()
    proc = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=10m", "tmpfs", str(mnt)], capture_output=True)
    if proc.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {proc.stderr.decode().strip() or proc.returncode}")
    try:
        assert _export("osp", mnt, "--force", "--exchange", "jacobi") == 2
        assert "is a mount point" in _one_error(capsys, "export osp")
        assert list(mnt.iterdir()) == []
    finally:
        subprocess.run(["umount", str(mnt)], check=True)
    assert [p.name for p in tmp_path.iterdir()] == ["mnt"]


def test_a_parameter_set_that_claims_gigabytes_is_refused_before_it_is_extracted(
    unpacked: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # a named .ssv entry was extracted whole (a bomb's gigabytes into TMPDIR), and only then refused by its size
    _edit_ssd(unpacked, "<ssd:ParameterBinding>", '<ssd:ParameterBinding source="big.ssv">')
    text = (unpacked / ssp.SSD_NAME).read_text()
    text = text[: text.index("<ssd:ParameterValues>")] + text[text.index("</ssd:ParameterValues>") + 22 :]
    (unpacked / ssp.SSD_NAME).write_text(text)
    archive = _repacked(unpacked, tmp_path / "big.ssp")
    size = 8 << 24  # 128 MiB of blanks: over the limit, quick to write
    with zipfile.ZipFile(archive, "a", zipfile.ZIP_DEFLATED) as zf, zf.open("big.ssv", "w", force_zip64=True) as f:
        for _ in range(8):
            f.write(b" " * (1 << 24))
    assert _run(archive, tmp_path / "out") == 2
    line = _one_error(capsys, "run")
    assert f"{archive}: big.ssv is {size:,} bytes" in line, line


@pytest.mark.parametrize("value", ["NaN", "INF", "-0.01", "0"])
def test_a_bound_step_parameter_that_is_no_step_is_said_so(
    unpacked: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], value: str
) -> None:
    # controller.Ts = NaN "differs from the controller step 0.01 s of the mk:CoSimulation annotation"
    _edit_ssd(unpacked, '<ssv:Real value="0.01"', f'<ssv:Real value="{value}"')
    assert _run(unpacked, tmp_path / "out") == 2
    line = _one_error(capsys, "run")
    assert "ssv:Parameter controller.Ts = " in line, line
    assert "it must be a finite number > 0" in line, line


def test_ssp_write_keeps_a_file_that_appears_while_it_writes(fmus: dict[str, Path], tmp_path: Path) -> None:
    """Without ``replace``, a file made at ``out`` after the existence check is kept: the write is refused.

    Once the archive was renamed over it (``os.replace`` after the check).
    """

    from cosim.config import RunConfig
    from cosim.errors import ConfigError

    out = tmp_path / "MK.ssp"

    def someone_writes() -> bool:  # asked just before the rename, after every check
        out.write_text("results of another program")
        return False

    with pytest.raises(ConfigError, match="exists; give --force to replace it"):
        ssp.write(RunConfig(), fmus, out, replace=False, should_stop=someone_writes)
    assert out.read_text() == "results of another program"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["MK.ssp"]  # no temporary left


def test_ssp_write_gives_the_archive_the_mode_of_a_new_file(fmus: dict[str, Path], tmp_path: Path) -> None:

    from cosim.config import RunConfig

    mask = os.umask(0o027)
    try:
        written = ssp.write(RunConfig(), fmus, tmp_path / "MK.ssp", replace=False)
    finally:
        os.umask(mask)
    assert stat.S_IMODE(written.stat().st_mode) == 0o640


def test_a_sweep_refuses_an_fmu_with_an_entry_outside_its_folder_before_any_point(
    fmus: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """``cosim sweep --fmu`` checks the archive up front, as ``cosim run SYSTEM.ssp`` does.

    Once only the workers' extraction refused it, and the sweep exited 0.
    """
    hostile = tmp_path / "hostile.fmu"
    shutil.copy(fmus["plant"], hostile)
    with zipfile.ZipFile(hostile, "a") as zf:
        zf.writestr("../escaped.txt", "outside")
    out = tmp_path / "sweep"
    options = ["--grid", "plant.mc=7,8", "--stop-time", "0.1", "--fmu", f"plant={hostile}", "--out", str(out)]
    code = main(["sweep", *options])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    [line] = err
    assert line.startswith("cosim sweep: error: --fmu 'plant=")
    assert line.endswith("entry '../escaped.txt' climbs out of the folder (..); refused"), line
    assert not out.exists()
    assert not (tmp_path.parent / "escaped.txt").exists()
