"""pipeline.parallel: the one mapper, and a real dask cluster on 127.0.0.1 (issue 11)."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from pipeline import parallel
from pipeline.errors import ConfigError


def _square(x: int) -> int:
    return x * x


def _die(x: int) -> int:
    os._exit(3)  # a worker that dies (as a native crash would)


def test_inprocess_keeps_order_and_is_the_default():
    with parallel.mapper(None) as m:
        assert (m.kind, m.name) == ("inprocess", "inprocess")
        assert m.map(_square, [3, 1, 2]) == [9, 1, 4]
        assert m(_square, []) == []


def test_process_pool_gives_the_inprocess_results():
    with parallel.mapper("processes", jobs=2) as m:
        assert m.kind == "processes" and m.workers == 2
        assert m.map(_square, range(7)) == [x * x for x in range(7)]


def test_a_dead_worker_is_an_error_not_a_fallback():
    with parallel.mapper("processes", jobs=1) as m:
        with pytest.raises(parallel.WorkerError, match=r"a worker process died while "
                                                       r"running dying"):
            m.map(_die, [1, 2], label="dying")


def test_scheduler_errors_name_the_allowed_values():
    with pytest.raises(ConfigError, match=r"unknown scheduler 'nowhere': expected one of "
                                          r"inprocess, processes, local or a dask scheduler "
                                          r"address like tcp://HOST:PORT"):
        with parallel.mapper("nowhere"):
            pass
    with pytest.raises(ConfigError, match=r"jobs must be >= 1, got 0"):
        with parallel.mapper("processes", jobs=0):
            pass


def test_unreachable_scheduler_is_named():
    with pytest.raises(ConfigError, match=r"cannot reach the dask scheduler at "
                                          r"tcp://127.0.0.1:9"):
        with parallel.mapper("tcp://127.0.0.1:9"):
            pass


# --------------------------------------------------------------------------- a real cluster
def _wait_for(path: Path, procs: list[subprocess.Popen], timeout: float = 60.0) -> None:
    t0 = time.monotonic()
    while not path.exists() or not path.read_text().strip():
        if any(p.poll() is not None for p in procs):
            raise RuntimeError("dask process exited early")
        if time.monotonic() - t0 > timeout:
            raise TimeoutError(f"{path} not written within {timeout} s")
        time.sleep(0.2)


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    """``dask scheduler`` and one ``dask worker`` on 127.0.0.1, stopped after the tests."""
    import json

    d = tmp_path_factory.mktemp("dask")
    sched_file = d / "scheduler.json"
    exe = Path(sys.executable).parent / "dask"
    env = {**os.environ, "PIPELINE_PROGRESS": "0"}
    sched = subprocess.Popen([str(exe), "scheduler", "--host", "127.0.0.1", "--port", "0",
                              "--no-dashboard", "--scheduler-file", str(sched_file)],
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env,
                             cwd=d)
    procs = [sched]
    try:
        _wait_for(sched_file, procs)
        address = json.loads(sched_file.read_text())["address"]
        assert address.startswith("tcp://127.0.0.1:")
        worker = subprocess.Popen([str(exe), "worker", address, "--nworkers", "1",
                                   "--nthreads", "1", "--no-dashboard", "--host",
                                   "127.0.0.1", "--local-directory", str(d)],
                                  stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                                  env=env, cwd=d)
        procs.append(worker)
        from distributed import Client

        with Client(address, timeout="30s") as c:
            c.wait_for_workers(1, timeout=60)
        yield address
    finally:
        for p in reversed(procs):
            p.terminate()
        for p in reversed(procs):
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


def test_floors_sweep_on_a_tcp_scheduler_equals_inprocess(cluster):
    from pipeline.model import floors as fl
    from _floors_data import small_config

    cfg = small_config(chunk_size=4)  # several tasks per sweep
    ref = fl.compute_sweeps(cfg, names=("building_mass",))
    with parallel.mapper(cluster) as m:
        assert m.kind == "dask" and m.name == cluster
        got = fl.compute_sweeps(cfg, mapper=m, names=("building_mass",))
    for key in ("ipe_pct", "peak_interactive_N", "peak_noninteractive_N"):
        a, b = ref["building_mass"][key], got["building_mass"][key]
        assert a.shape == b.shape and a.size > 4
        np.testing.assert_array_equal(a, b)  # the same chunks, the same kernel: bit-identical


def test_identification_on_a_tcp_scheduler_equals_inprocess(cluster, tmp_path):
    import shutil

    import _identify_data as data
    from pipeline.config import IdentifyConfig
    from pipeline.stages import identify as idm

    path = tmp_path / "a.h5"
    data.make_archive(path, reps=2, tests=("T02",), seed=4)
    copy = tmp_path / "b.h5"
    shutil.copyfile(path, copy)
    cfg = IdentifyConfig(mass_step_frac=0.05, freq_step_hz=5.0, zeta_step=0.05,
                         rep_mass_step_frac=0.1, rep_freq_step_hz=10.0, rep_zeta_step=0.1,
                         chunk_size=500)  # a coarse grid in many chunks: several tasks
    local = idm.run(path, config=cfg, model="linear")
    remote = idm.run(copy, config=cfg, model="linear", scheduler=cluster)
    assert local["scheduler"] == "inprocess" and remote["scheduler"] == cluster
    assert remote["parameters"] == local["parameters"]
    assert remote["cost_n2"] == local["cost_n2"]
    a, b = idm.load_result(path, model="linear"), idm.load_result(copy, model="linear")
    np.testing.assert_array_equal(a["grid"]["profile_freq_hz"], b["grid"]["profile_freq_hz"])
    np.testing.assert_array_equal(a["repetitions"]["x"], b["repetitions"]["x"])


def _no_times(x):
    """A record without its wall times (the only part that may differ between runs)."""
    if isinstance(x, dict):
        return {k: _no_times(v) for k, v in x.items() if not k.endswith("seconds")}
    if isinstance(x, list):
        return [_no_times(v) for v in x]
    return x


@pytest.mark.slow
def test_diagnose_check_on_a_tcp_scheduler_equals_inprocess(cluster, tmp_path):
    """Issue 16: the proof matrix distributed over dask through the one mapper gives the
    same record: a real case (a session generated, staged and diagnosed, the oracle beside
    it), small searches, in this process and on the cluster's worker."""
    import dataclasses

    from pipeline import config as cfgmod
    from pipeline.workflows import diagnose_check as dc

    cfg = cfgmod.Config()
    cfg = dataclasses.replace(cfg, diagnose=dataclasses.replace(cfg.diagnose,
                                                                **dc.QUICK["diagnose"]))
    kw = dict(strengths=[1], seeds=1, effects=["two_body"], pairs=(), null=False,
              unregistered=[], oracle=True, config=cfg, repetitions=(4, 2))
    here = dc.check(scheduler="inprocess", work=tmp_path / "a", **kw)
    there = dc.check(scheduler=cluster, work=tmp_path / "b", **kw)
    assert here["settings"]["scheduler"] == "inprocess"
    assert there["settings"]["scheduler"] == cluster
    assert [r["kind"] for r in here["cases"]] == ["single"] and "oracle" in here["cases"][0]
    assert not any(r.get("error") for r in here["cases"])
    assert _no_times(there["cases"]) == _no_times(here["cases"])
    assert there["limits"] == here["limits"]
