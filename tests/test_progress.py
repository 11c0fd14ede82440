"""pipeline.progress: the plain-line format in logs, the ~10 % cadence, the terminal line,
silence, nesting, and the on_progress callbacks of the numerics."""

from __future__ import annotations

import io
import re
import subprocess
import sys

import numpy as np
import pytest

from pipeline import progress as P


class Clock:
    """A clock the test advances by hand (seconds)."""

    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def plain_task(label="identify linear", total=16, unit="chunks", **kw):
    buf, clock = io.StringIO(), Clock()
    t = P.Task(label, total, unit=unit, stream=buf, tty=False, clock=clock, show=True, **kw)
    return t, buf, clock


LINE = re.compile(r"^(?P<label>.+): (?P<done>\d+)/(?P<total>\d+) (?P<unit>\w+) "
                  r"\((?P<pct>\d+) %\), (?P<elapsed>[\d.]+) s elapsed, ETA (?P<eta>[\d.]+) s$")


def test_plain_lines_name_label_count_elapsed_and_eta():
    t, buf, clock = plain_task()
    with t:
        for i in range(16):
            clock.t += 1.5
            t.update(i + 1)
    lines = buf.getvalue().splitlines()
    # a line each time another tenth is done (9 of them before the end), and the last one
    assert len(lines) == 10
    first = LINE.match(lines[0])
    assert first, lines[0]
    assert first["label"] == "identify linear" and first["unit"] == "chunks"
    assert (first["done"], first["total"], first["pct"]) == ("2", "16", "12")
    assert first["elapsed"] == "3.0"
    # 2 of 16 took 3 s: 14 more at that rate take 21 s
    assert first["eta"] == "21"
    tenths = [int(LINE.match(x)["done"]) * 10 // 16 for x in lines[:-1]]
    assert tenths == list(range(1, 10))
    assert lines[-1] == "identify linear: 16/16 chunks (100 %), done in 24 s"


def test_cadence_is_about_every_tenth_whatever_the_total():
    for total in (3, 7, 10, 25, 1000, 65536):
        t, buf, clock = plain_task(total=total)
        with t:
            for i in range(total):
                clock.t += 0.01
                t.update(i + 1)
        lines = buf.getvalue().splitlines()
        assert 1 <= len(lines) <= 10, (total, lines)
        if total >= 10:
            assert len(lines) == 10, total
        done = [int(re.search(r": (\d+)/", x)[1]) for x in lines]
        assert done[-1] == total
        # one line in each tenth passed (never two in the same tenth), then the last one
        tenths = [d * 10 // total for d in done[:-1]]
        assert tenths == sorted(set(tenths)) and all(1 <= x <= 9 for x in tenths), \
            (total, done)


def test_big_jumps_print_one_line_and_a_growing_total_is_followed():
    t, buf, clock = plain_task(total=100, unit="cases")
    with t:
        clock.t += 1
        t.update(55)           # 0 -> 55 %: one line, not five
        clock.t += 1
        t.update(60, 200)      # more work found: 30 %, no new tenth passed
        clock.t += 1
        t.update(200)
    lines = buf.getvalue().splitlines()
    assert lines[0].startswith("identify linear: 55/100 cases (55 %), 1.0 s elapsed")
    assert len(lines) == 2 and lines[1] == "identify linear: 200/200 cases (100 %), done in 3.0 s"


def test_an_interrupted_task_says_where_it_stopped():
    t, buf, clock = plain_task(total=8)
    with pytest.raises(RuntimeError, match="boom"):
        with t:
            clock.t += 2
            t.update(3)
            raise RuntimeError("boom")
    assert buf.getvalue().splitlines()[-1] == \
        "identify linear: 3/8 chunks (38 %), stopped after 2.0 s"


def test_unknown_total_prints_counts_now_and_then():
    t, buf, clock = plain_task(total=None, unit="fits")
    with t:
        for i in range(30):
            clock.t += 1
            t.update(i + 1)
    lines = buf.getvalue().splitlines()
    assert lines[0] == "identify linear: 10 fits, 10 s elapsed"
    assert len(lines) == 4 and lines[-1] == "identify linear: 30 fits, done in 30 s"


def test_terminal_line_is_redrawn_in_place_and_ends_with_a_newline():
    buf, clock = io.StringIO(), Clock()
    with P.Task("diagnose linear", 4, unit="fits", stream=buf, tty=True, clock=clock,
                show=True) as t:
        for i in range(4):
            clock.t += 1
            t.update(i + 1)
    out = buf.getvalue()
    assert out.count("\n") == 1 and out.endswith("\n")
    frames = out.rstrip("\n").split("\r")[1:]
    assert frames[0].startswith("diagnose linear [" + "." * P.BAR_WIDTH + "] 0/4 fits")
    assert "[" + "#" * (P.BAR_WIDTH // 2) + "." * (P.BAR_WIDTH // 2) + "] 2/4 fits  2.0 s, " \
        "ETA 2.0 s" in out
    assert frames[-1].rstrip() == "diagnose linear [" + "#" * P.BAR_WIDTH + \
        "] 4/4 fits  done in 4.0 s"


def test_terminal_redraws_are_throttled():
    buf, clock = io.StringIO(), Clock()
    with P.Task("grid", 10000, stream=buf, tty=True, clock=clock, show=True) as t:
        for i in range(10000):
            clock.t += 1e-4   # 1 s in all: about ten redraws, not ten thousand
            t.update(i + 1)
    assert 5 <= buf.getvalue().count("\r") <= 15


def test_silenced_by_the_environment(monkeypatch, capsys):
    monkeypatch.setenv("PIPELINE_PROGRESS", "0")
    assert not P.enabled()
    assert list(P.progress([1, 2, 3], label="x")) == [1, 2, 3]
    with P.task("y", 3) as t:
        t.advance(3)
        assert t.done == 3 and not t.show   # counts all the same
    assert capsys.readouterr().err == ""


def test_progress_generator_counts_each_item_when_its_body_is_done(monkeypatch, capsys):
    monkeypatch.setenv("PIPELINE_PROGRESS", "1")
    seen = []
    for x in P.progress(range(20), label="peaks", unit="trials"):
        seen.append(x)
    err = capsys.readouterr().err.splitlines()   # captured: not a terminal, plain lines
    assert seen == list(range(20))
    assert err[0].startswith("peaks: 2/20 trials (10 %)")
    assert err[-1].startswith("peaks: 20/20 trials (100 %), done in")


def test_a_task_inside_another_is_silent(monkeypatch, capsys):
    monkeypatch.setenv("PIPELINE_PROGRESS", "1")
    with P.task("diagnose-check", 2, unit="sessions") as outer:
        for _ in range(2):
            for _ in P.progress(range(5), label="screen"):
                pass
            outer.advance()
    err = capsys.readouterr().err
    assert "screen" not in err and "diagnose-check: 2/2 sessions" in err
    # and once the outer one ended, a new task shows again
    for _ in P.progress(range(2), label="after"):
        pass
    assert "after: 2/2" in capsys.readouterr().err


def test_worker_processes_show_nothing():
    code = ("import multiprocessing as mp, os\n"
            "os.environ['PIPELINE_PROGRESS'] = '1'\n"
            "from pipeline import progress\n"
            "if __name__ == '__main__':\n"
            "    with mp.get_context('spawn').Pool(1) as p:\n"
            "        print(progress.enabled(), p.apply(progress.enabled))\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == ["True", "False"]


def test_durations_for_people():
    assert [P.duration(s) for s in (0.04, 9.94, 12.4, 61, 3725)] == \
        ["0.0 s", "9.9 s", "12 s", "1 min 01 s", "1 h 02 min"]


# --------------------------------------------------------------------------- callbacks
def test_map_progress_reports_batches_and_changes_nothing():
    from pipeline.model.identification.search import map_progress
    from pipeline.parallel import INPROCESS

    calls = []
    items = list(range(7))
    plain = map_progress(INPROCESS, lambda x: x * x, items)
    told = map_progress(INPROCESS, lambda x: x * x, items,
                        on_progress=lambda d, t: calls.append((d, t)), done=3, total=20)
    assert plain == told == [x * x for x in items]
    assert calls == [(3 + k, 20) for k in range(1, 8)]

    class Two:  # a mapper of two workers gets batches of two
        workers = 2
        seen: list = []

        def __call__(self, fn, batch):
            self.seen.append(len(batch))
            return [fn(b) for b in batch]

    m, calls = Two(), []
    out = map_progress(m, lambda x: -x, items, on_progress=lambda d, t: calls.append(d),
                       weight=[1, 2, 3, 4, 5, 6, 7])
    assert out == [-x for x in items] and m.seen == [2, 2, 2, 1]
    assert calls == [3, 10, 21, 28]
    # many items on a pool: batches of about a tenth, whole multiples of the workers
    m.seen, calls = [], []
    out = map_progress(m, lambda x: x, list(range(45)), on_progress=lambda d, t:
                       calls.append(d))
    assert out == list(range(45)) and m.seen == [6] * 7 + [3]
    assert calls == [6, 12, 18, 24, 30, 36, 42, 45]


def test_grid_search_reports_every_chunk_and_the_same_optimum():
    from pipeline.model.identification import search
    from pipeline.model.identification.space import linear_space

    space = linear_space(dummy_mass=1.0, mass_range_frac=(0.2, 1.0),
                         freq_range_hz=(10.0, 50.0), zeta_range=(0.01, 0.5))
    axes = (np.linspace(0.2, 1.0, 9), np.linspace(10, 50, 11), np.linspace(0.01, 0.5, 5))

    def cost(p):
        return (p["mass"] - 0.6) ** 2 + (p["stiffness"] / 1e4 - 3.0) ** 2 + p["damping"]

    calls = []
    a = search.grid_search(space, axes, cost, chunk=50)
    b = search.grid_search(space, axes, cost, chunk=50, on_progress=lambda d, t:
                           calls.append((d, t)))
    assert a.best_index == b.best_index
    np.testing.assert_array_equal(a.cost, b.cost)
    n_chunks = -(-9 * 11 * 5 // 50)
    assert calls == [(k, n_chunks) for k in range(1, n_chunks + 1)]


def test_fit_count_revises_its_total_and_ends_at_what_was_done():
    from pipeline.model.diagnosis import FitCount

    told = []
    c = FitCount(lambda d, t: told.append((d, t)))
    c.plan(before=1, rounds=3, candidates=6)     # 1 + 6 + 5 + 4
    assert told[-1] == (0, 16)
    c.add()
    c.plan(rounds=3, candidates=6)
    c.reporter()(7, 16)                          # round 1's six candidates done
    c.plan(rounds=2, candidates=4)               # fewer apply than expected
    assert told[-1] == (7, 7 + 4 + 3)
    c.reporter()(11, 14)
    c.finish()                                   # selection stopped after round 2
    assert told[-1] == (11, 11)
    assert all(d <= t for d, t in told)


def test_identify_progress_overhead_is_negligible():
    """A callback per unit of work: measured here per call against a budget far below a
    grid chunk's cost (a chunk of 65,536 simulations takes ~0.2 s)."""
    import time

    t = P.Task("x", 100000, stream=io.StringIO(), tty=False, show=True)
    t0 = time.perf_counter()
    for i in range(100000):
        t.update(i + 1)
    per_call = (time.perf_counter() - t0) / 100000
    assert per_call < 5e-5, per_call   # identify makes ~60 calls: < 3 ms in all
