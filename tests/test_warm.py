"""Tests of pipeline.workflows.warm (the kernels compiled ahead of the stages by make run)."""

from __future__ import annotations

import pytest

from pipeline.workflows import warm


def test_unknown_family_is_refused_by_name():
    with pytest.raises(KeyError, match="unknown kernel family 'gpu'"):
        warm.warm("gpu")
    assert warm.main(["gpu"]) == 2


def test_injury_family_compiles_and_the_main_reports_each_family(capsys):
    assert warm.warm("injury") >= 0.0
    assert warm.main(["injury"]) == 0
    assert "kernel injury: ready in" in capsys.readouterr().err
