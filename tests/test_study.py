"""The study in docs/ runs, and a small slice of it shows what its text says."""

from __future__ import annotations

import importlib.util
from pathlib import Path
from types import ModuleType

import numpy as np

STUDY = Path(__file__).resolve().parents[1] / "docs" / "study.py"


def _study() -> ModuleType:
    spec = importlib.util.spec_from_file_location("mk_study", STUDY)
    assert spec is not None
    assert spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_study_slice(tmp_path: Path, fmus: dict[str, Path]) -> None:
    study = _study()
    encoders = (("ideal encoder", {"encoder_counts": 0}), ("256 counts/rev", {"encoder_counts": 256}))
    by_encoder, by_delay = study.sweep(
        periods=(0.005, 0.02), encoders=encoders, delay_periods=(0.02,), delays=(0.0, 1.0)
    )
    assert by_encoder.shape == (2, 2)
    assert by_delay.shape == (1, 2)
    assert by_encoder[0, 0] < by_encoder[0, 1]  # ideal encoders: faster sampling, smaller odometry error
    assert by_encoder[1, 0] > by_encoder[1, 1]  # 256 counts: faster sampling is worse
    assert by_delay[0, 0] < by_delay[0, 1]  # a delay of one sample costs accuracy on the Lissajous figure
    study.figure(by_encoder, by_delay, tmp_path / "study.png", (0.005, 0.02), encoders, (0.02,), (0.0, 1.0))
    assert (tmp_path / "study.png").read_bytes()[:4] == b"\x89PNG"
    assert np.isfinite(by_encoder).all()
