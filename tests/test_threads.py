"""The threaded kernel (reference_dem.threads): the same result files whatever the thread count, and the serial
kernel's trajectory bit for bit.

The threaded kernel runs from threads.THREADS_FROM discs; here it is lowered so that 3000 discs (two blocks of
2048, so pairs that join blocks and both passes are exercised) run it in seconds. A small skin makes the list
rebuild every few steps (the parallel rebuild, build_verlet_blocks, after the first). Run time: ~15 s with a warm
numba cache, ~40 s CPU cold (compiling the threaded kernel and the serial one).
"""
import json
from pathlib import Path

import numba
import numpy as np
import pytest

from reference_dem import threads
from reference_dem.case import case_from_dict
from reference_dem.engine import Simulation, run_case
from reference_dem.packing import dense_packing, dense_compression

N = 3000
TWO = pytest.mark.skipif(numba.config.NUMBA_NUM_THREADS < 2, reason="needs two cores")


@pytest.fixture
def threaded(monkeypatch):
    monkeypatch.setattr(threads, "THREADS_FROM", 1000)


def _case(tmp_path: Path):
    st = dense_packing(N, seed=3)
    path = tmp_path / "dense.json"
    path.write_text(json.dumps(st))
    raw = dense_compression(str(path), N, st["walls"][1]["point"][0], st["walls"][3]["point"][1], duration=0.012)
    raw["neighbours"] = {"skin": 0.0004}
    raw["output"] = {"series_every": 20, "snapshot_every": 60}
    return case_from_dict(raw)


def _files(d: Path) -> dict[str, bytes]:
    return {p.relative_to(d).as_posix(): p.read_bytes() for p in sorted(d.rglob("*"))
            if p.is_file() and p.name != "meta.json"}


@TWO
def test_one_and_two_threads_write_the_same_bytes(tmp_path, threaded):
    case = _case(tmp_path)
    metas, files = [], []
    for t in (1, 2):
        metas.append(run_case(case, tmp_path / f"t{t}", threads=t))
        files.append(_files(tmp_path / f"t{t}"))
    assert [m["engine"]["threads"] for m in metas] == [1, 2]
    assert {m["engine"]["kernel"] for m in metas} == {"threaded"}
    assert metas[0]["steps"] == metas[1]["steps"] == 120
    assert files[0].keys() == files[1].keys() and "series.csv" in files[0]
    assert [k for k in files[0] if files[0][k] != files[1][k]] == []


def test_threaded_kernel_moves_the_discs_as_the_serial_one(tmp_path, monkeypatch):
    case = _case(tmp_path)
    sims = []
    for limit in (10 ** 9, 1000):              # serial, then threaded on one thread
        monkeypatch.setattr(threads, "THREADS_FROM", limit)
        sim = Simulation(case, threads=1)
        sim.set_wall_motions(case.stages[0].walls)
        sim.advance(120)
        sims.append(sim)
    ser, thr = sims
    assert not ser.threaded and thr.threaded and thr.info[3] > 3        # rebuilt, in parallel, several times
    assert thr.scratch.cstart[-1] > 0                                     # pairs joining the two blocks
    for name in ("pos", "vel", "omega", "force", "torque", "fdamp", "tdamp", "wforce", "wpoint", "hist"):
        a, b = getattr(ser, name), getattr(thr, name)
        assert np.array_equal(a[:ser.start[-1]] if name == "hist" else a, b[:ser.start[-1]] if name == "hist" else b)
    # the energy accumulators are summed per block: the same up to rounding, never more
    assert np.allclose(ser.acc, thr.acc, rtol=1e-12, atol=0.0)


def test_thread_count_is_checked(monkeypatch):
    monkeypatch.setenv("CROSSDEM_THREADS", "0")
    with pytest.raises(ValueError, match="CROSSDEM_THREADS"):
        threads.thread_count()
    monkeypatch.setenv("CROSSDEM_THREADS", "1")
    assert threads.thread_count() == 1 and threads.thread_count(1) == 1
    assert threads.block_size(10 ** 4) == 2048 and threads.block_size(10 ** 5) == 6250
    assert threads.block_size(10 ** 6) == 62500 and threads.block_size(10 ** 7) == 65536
