"""Tests of pipeline.reporting.markdown (the reproduction report): the report is assembled from the archives only."""

from __future__ import annotations

import re

import pytest

from pipeline.config import IdentifyConfig, ValidateConfig
from pipeline.errors import ArchiveError
from pipeline.reporting import markdown as reproduction
from pipeline.stages import floors, identify, validate

import _identify_data as data
from test_floors import small_config

# Reduced grids around the known child (as tests/test_validate.py) to stay fast.
CFG = IdentifyConfig(mass_range_frac=(0.35, 0.55), freq_range_hz=(70.0, 100.0),
                     zeta_range=(0.10, 0.30), bilinear_restarts=2, bilinear_popsize=8,
                     bilinear_maxiter=30, rep_bilinear_popsize=4, rep_bilinear_maxiter=5,
                     rep_mass_step_frac=0.05, rep_freq_step_hz=5.0, rep_zeta_step=0.05)


def test_report_carries_the_archives_numbers(tmp_path):
    session = tmp_path / "a.h5"
    data.make_archive(session, body=dict(mass_frac=0.45, freq_hz=85.0, zeta=0.18), reps=1,
                      seed=3)
    identify.run(session, config=CFG, model="linear")
    identify.run(session, config=CFG, model="bilinear")
    validate.run(session, config=ValidateConfig())
    fl = tmp_path / "floors.h5"
    s = floors.run(fl, config=small_config())
    out = reproduction.write(session, tmp_path / "docs" / "reproduction.md", floors_archive=fl)
    md = out.read_text()
    # the identified linear mass fraction, as stored, is what the table shows
    m = identify.summary(session, model="linear")["parameters"]["mass_frac"]
    assert re.search(rf"\| linear \| mass_frac % of dummy \| 60\.00 \| {100 * m:.2f} \|", md)
    assert f"{s['sweeps']['raised_mass']['ipe_max_pct']:.1f} %" in md
    # diagnose was not run on this archive: said so, not invented
    assert "## Diagnosis of the remaining gap" in md and "Not run:" in md


def test_missing_identification_is_a_clear_error(tmp_path):
    session = tmp_path / "a.h5"
    data.make_archive(session, body=dict(mass_frac=0.45, freq_hz=85.0, zeta=0.18), reps=1,
                      seed=3)
    with pytest.raises(ArchiveError, match="identify|validate"):
        reproduction.build(session, floors_archive=tmp_path / "none.h5")
