"""The malformed-input corpus (issue 12): no traceback, no hang, no lost good trial, no raw
input modified, over every damaged C3D of the catalogue (tests/corpus.py) mixed with good
trials and ingested with the real ``pipeline ingest`` CLI, and over every broken session
of tests/broken_sessions.py. Then the checker itself is shown to catch each kind of
violation it claims to (a crashed, hung, tracebacking or input-writing CLI, a refused
harmless file, a wrong value), so a clean corpus run means something.
"""

from __future__ import annotations

import collections
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import broken_sessions
from corpus import (MUST_READ, READ_OR_REFUSE, C3DCase, Report, c3d_cases, check_c3d,
                    check_sessions, make_bases, pipeline_cmd)

HERE = Path(__file__).resolve().parent


def _show(report: Report, n: int = 25) -> str:
    return json.dumps(report.violations[:n], indent=1)


#: Cases the test always runs (the families the corpus first found problems in); the rest
#: of the test's share is an evenly spaced selection of the catalogue. ``make fuzz`` runs
#: the whole catalogue and 800 random cases more.
NEEDLES = (".bytes.header.", ".bytes.param.", ".bytes.data.", "trunc.block_", "trunc.rec_",
           "data.fz_peak=nan", "data.fz_peak=inf", "data.point_x=inf", "plate.type=99",
           "corners.all_nan", "origin.nan", "units.fz=ff", "labels.point_dup",
           "labels.point_e9", "labels.point_slash", "frames.header_last=200",
           "used.analog=1000", "scale.header", "scale.point", "used.point=0",
           "data_start.header=0")
#: C3D cases checked by the test suite (with the >= 277 broken sessions: over 550 cases).
N_TEST_C3D = 280


@pytest.fixture(scope="module")
def catalogue(tmp_path_factory):
    return c3d_cases(None, work=tmp_path_factory.mktemp("corpus_catalogue"))


@pytest.fixture(scope="module")
def c3d_run(catalogue, tmp_path_factory):
    out = tmp_path_factory.mktemp("corpus_c3d")
    idx = set(np.linspace(0, len(catalogue) - 1, N_TEST_C3D).round().astype(int).tolist())
    cases = [c for i, c in enumerate(catalogue)
             if i in idx or any(n in c.name for n in NEEDLES)]
    report = Report()
    check_c3d(cases, out, report)
    return cases, report


@pytest.fixture(scope="module")
def session_run(tmp_path_factory):
    from corpus import CLI_SESSION_CASES

    out = tmp_path_factory.mktemp("corpus_sessions")
    report = Report()
    check_sessions(out, report, cli_names=CLI_SESSION_CASES)
    return report


# --------------------------------------------------------------------------- the corpus
def test_corpus_is_big_and_covers_every_family(catalogue, c3d_run, session_run):
    checked, _ = c3d_run
    cases = catalogue
    n_sessions = session_run.counts["session_cases"]
    assert len(checked) + n_sessions >= 550
    assert n_sessions >= 120
    families = collections.Counter(c.name.split(".")[1] for c in cases)
    for fam in ("trunc", "bytes", "header", "rate", "scale", "offset", "plate", "channel",
                "corners", "origin", "cal", "units", "labels", "used", "frames",
                "data_start", "record", "data"):
        assert families[fam] >= 5, (fam, families)
    names = {c.name for c in cases}
    for needle in (".bytes.header.", ".bytes.param.", ".bytes.data.", "trunc.block_",
                   "trunc.rec_", "data.fz_peak=nan", "data.point_x=inf", "plate.type=99",
                   "corners.all_nan", "origin.nan", "units.fz=ff", "labels.point_dup",
                   "frames.header_last=200", "used.analog=1000"):
        assert any(needle in n for n in names), needle
    assert {c.base for c in cases} == {"type2", "type4", "type3", "type1", "plateonly",
                                       "twoplates", "int16"}
    expect = collections.Counter(c.expect for c in cases)
    assert expect[MUST_READ] >= 100 and expect[READ_OR_REFUSE] >= 400
    assert len(names) == len(cases)


def test_every_c3d_case_is_accounted_for(c3d_run):
    cases, report = c3d_run
    assert set(report.outcomes) == {c.name for c in cases}
    # the corpus is not all one outcome: files are read and refused for many reasons
    outcomes = collections.Counter(report.outcomes.values())
    assert outcomes["read"] >= 150
    assert len([o for o in outcomes if o.startswith("failed:")]) >= 8, outcomes


def test_no_c3d_case_violates(c3d_run):
    _, report = c3d_run
    assert not report.violations, _show(report)


def test_no_session_case_violates(session_run):
    assert not session_run.violations, _show(session_run)


def test_session_cases_through_the_cli(session_run):
    from corpus import CLI_SESSION_CASES

    got = {k: v for k, v in session_run.outcomes.items() if k.startswith("session.cli.")}
    assert len(got) == len(CLI_SESSION_CASES)
    # documented exit status: 0 when the session loads, 1 when it is refused
    assert got["session.cli.good"] == "exit:0"
    assert got["session.cli.manifest_random_bytes"] == "exit:1"
    assert got["session.cli.manifest_is_fifo"] == "exit:1"


# --------------------------------------------------------------------------- the generator
def test_generator_is_deterministic(tmp_path):
    a = c3d_cases(None, work=tmp_path / "a")
    n = len(a) + 30
    one = c3d_cases(n, work=tmp_path / "b", seed=5)
    two = c3d_cases(n, work=tmp_path / "c", seed=5)
    other = c3d_cases(n, work=tmp_path / "d", seed=6)
    assert [c.name for c in one] == [c.name for c in two]
    assert all(x.make() == y.make() for x, y in zip(one[-30:], two[-30:]))
    assert [c.name for c in one][:len(a)] == [c.name for c in a]
    assert [c.name for c in one[-30:]] != [c.name for c in other[-30:]]
    few = c3d_cases(40, work=tmp_path / "e")
    assert len(few) == 40 and len({c.name.split(".")[1] for c in few}) >= 10


def test_damage_lands_where_the_name_says(tmp_path):
    cases = {c.name: c for c in c3d_cases(None, work=tmp_path)}
    bases = make_bases(tmp_path / "bases")
    b = bases["type2"]
    cut = cases["type2.trunc.data_0"].make()
    assert len(cut) == b.data_start
    assert cases["type2.trunc.data_end"].make() == b.raw[:b.data_end]
    d = cases["type2.data.fz_peak=nan"].make()
    diff = [i for i in range(len(b.raw)) if d[i] != b.raw[i]]
    assert len(diff) <= 4 and diff[0] >= b.analog_at(b.peak_sample, b.fz_channel)


# --------------------------------------------------------------------------- the checker fails
def _tiny(tmp_path, cases_or_none=None, **kw):
    out = tmp_path / "out"
    cases = cases_or_none if cases_or_none is not None else \
        [c for c in c3d_cases(None, work=out) if c.name in
         ("type2.trunc.data_0", "type2.units.fz=nt", "type4.data.emg_one=nan")]
    report = Report()
    check_c3d(cases, out, report, per_session=len(cases) + 2, good_per_session=2, **kw)
    return report


def _kinds(report):
    return {v["kind"] for v in report.violations}


def test_checker_passes_a_clean_tiny_corpus(tmp_path):
    report = _tiny(tmp_path)
    assert not report.violations, _show(report)
    assert report.outcomes["type2.trunc.data_0"].startswith("failed:")
    assert report.outcomes["type2.units.fz=nt"] == "read"


def test_checker_flags_refused_and_wrong_must_read_cases(tmp_path):
    bases = make_bases(tmp_path / "bases")
    raw = bases["type2"].raw
    cases = [C3DCase("type2.fake.cut_called_harmless", MUST_READ, "type2", 300.0,
                     lambda: raw[:2000]),
             C3DCase("type2.fake.wrong_truth", MUST_READ, "type2", 400.0, lambda: raw),
             C3DCase("type2.fake.cut_may_fail", READ_OR_REFUSE, "type2", 300.0,
                     lambda: raw[:2000])]
    report = _tiny(tmp_path, cases)
    by_case = {v["case"]: v["kind"] for v in report.violations}
    assert by_case == {"type2.fake.cut_called_harmless": "must_read_refused",
                       "type2.fake.wrong_truth": "must_read_wrong_value"}, by_case


def test_checker_flags_a_crashed_cli_and_names_the_lost_good_trials(tmp_path):
    segv = [sys.executable, "-c", "import os, signal; os.kill(os.getpid(), signal.SIGSEGV)"]
    report = _tiny(tmp_path, cmd=segv)
    assert {"crash", "lost_good"} <= _kinds(report)
    assert report.outcomes["type2.units.fz=nt"] == "triage:read"


def test_checker_flags_a_hung_cli(tmp_path):
    hang = [sys.executable, "-c", "import time; time.sleep(60)"]
    t0 = time.monotonic()
    report = _tiny(tmp_path, cmd=hang, session_timeout_s=1.0)
    assert "hang" in _kinds(report)
    assert time.monotonic() - t0 < 30


def test_checker_flags_a_traceback_and_bad_json(tmp_path):
    boom = [sys.executable, "-c", "raise RuntimeError('boom')"]
    report = _tiny(tmp_path, cmd=boom)
    assert {"traceback", "exit_status"} <= _kinds(report)
    quiet = [sys.executable, "-c", "print('not json')"]
    assert "bad_json" in _kinds(_tiny(tmp_path / "q", cmd=quiet))


def test_checker_flags_a_modified_input(tmp_path):
    # a "pipeline" that writes into one trial file of the session, then runs the real one
    script = ("import os, sys, pathlib\n"
              "t = sorted((pathlib.Path(sys.argv[2]) / 'trials').glob('c*.c3d'))[0]\n"
              "t.write_bytes(t.read_bytes() + b'x')\n"
              f"os.execv({pipeline_cmd()[0]!r}, [{pipeline_cmd()[0]!r}] + sys.argv[1:])\n")
    report = _tiny(tmp_path, cmd=[sys.executable, "-c", script])
    assert _kinds(report) == {"modified_input"}, _show(report)


def test_session_checker_flags_hangs_exceptions_and_writes(tmp_path, monkeypatch):
    from pipeline.stages import ingest

    def hang(session, **kw):
        time.sleep(30)

    def boom(session, **kw):
        raise KeyError("boom")

    def write(session, **kw):
        (Path(session) / "manifest.csv").write_text("x")
        return real(session, **kw)

    real = ingest.run
    for fake, kind in ((hang, "hang"), (boom, "traceback"), (write, "modified_input")):
        monkeypatch.setattr(ingest, "run", fake)
        report = Report()
        t0 = time.monotonic()
        check_sessions(tmp_path / kind, report, timeout_s=0.5, limit=1)
        assert time.monotonic() - t0 < 10
        assert kind in _kinds(report), _show(report)


def test_broken_sessions_are_the_ones_checked(session_run):
    names = {k[len("session."):] for k in session_run.outcomes
             if k.startswith("session.") and not k.startswith("session.cli.")}
    assert names == {c.name for c in broken_sessions.cases()}


# --------------------------------------------------------------------------- the make target
def test_command_line_prints_a_json_summary(tmp_path):
    res = subprocess.run([sys.executable, str(HERE / "corpus.py"), "--cases", "30", "--out",
                          str(tmp_path / "fuzz"), "--no-sessions"], capture_output=True,
                         text=True, timeout=300)
    doc = json.loads(res.stdout)
    assert doc["cases"] == 30 and doc["c3d_cases"] == 30
    assert res.returncode == (1 if doc["violations"] else 0), res.stderr[-2000:]
    assert sum(doc["by_outcome"].values()) == 30
    assert (tmp_path / "fuzz" / "cases.json").is_file()
    assert "Traceback" not in res.stderr
