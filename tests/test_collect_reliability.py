"""collect under faults and bad input: concurrent writers, short resumes, garbage and corrupt
files, a directory as --out (issue 13, items 1, 2, 4, 5, 6)."""

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from executor.sim.collect import CollectError, collect
from vpc.data import read_dataset

ROOT = Path(__file__).resolve().parents[1]


def vs(*args):
    return [sys.executable, "-m", "executor.app.cli", *map(str, args)]


def env():
    return dict(os.environ, MUJOCO_GL="egl", OMP_NUM_THREADS="1")


def one_line(stderr):
    lines = [ln for ln in stderr.strip().splitlines() if ln.strip()]
    assert len(lines) == 1, stderr
    return lines[0]


def listing(d):
    return sorted((str(p.relative_to(d)), p.stat().st_size if p.is_file() else -1) for p in d.rglob("*"))


@pytest.fixture(scope="module")
def three(tmp_path_factory):
    """A finished 3-episode train split (T=20)."""
    out = tmp_path_factory.mktemp("c") / "three.h5"
    collect("train", 3, 7, out, T=20, workers=1, progress=False)
    return out


def test_two_concurrent_collects_one_succeeds_and_the_file_reads_back(tmp_path):
    out = tmp_path / "C.h5"
    args = vs("collect", "--split", "train", "--episodes", 6, "--seed", 7, "--T", 20, "--workers", 1,
              "--quiet", "--out", out)
    procs = [subprocess.Popen(args, cwd=ROOT, env=env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                              text=True) for _ in range(2)]
    results = [(*p.communicate(timeout=300), p.returncode) for p in procs]
    results = [(rc, out_, err) for out_, err, rc in results]
    codes = sorted(rc for rc, _, _ in results)
    assert codes == [0, 2], results
    loser = next(err for rc, _, err in results if rc == 2)
    assert "error:" in one_line(loser)
    ds = read_dataset(out)  # every episode, frames included
    assert len(ds) == 6 and ds.names == [str(i) for i in range(6)]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["C.h5"]  # no lock, tmp or parts left


def test_a_held_lock_refuses_a_second_collect_before_any_work(tmp_path):
    from vpc.files import exclusive_lock

    out = tmp_path / "L.h5"
    with exclusive_lock(Path(str(out) + ".lock"), "busy"):
        with pytest.raises(CollectError, match="another collect"):
            collect("train", 1, 0, out, T=20, workers=1, progress=False)
        assert sorted(p.name for p in tmp_path.iterdir()) == ["L.h5.lock"]
    assert list(tmp_path.iterdir()) == []  # the lock file goes with its holder


def test_resume_with_fewer_episodes_is_refused_and_keeps_them(three, tmp_path):
    out = tmp_path / "s.h5"
    shutil.copy(three, out)
    before = out.read_bytes()
    with pytest.raises(CollectError, match=r"holds 3 episodes; pass --episodes 3 or more"):
        collect("train", 2, 7, out, T=20, workers=1, progress=False, resume=True)
    assert out.read_bytes() == before and sorted(p.name for p in tmp_path.iterdir()) == ["s.h5"]


def test_a_refused_resume_leaves_nothing_that_blocks_the_right_one(three, tmp_path, monkeypatch):
    import executor.sim.collect as C

    out = tmp_path / "X.h5"
    shutil.copy(three, out)
    before = listing(tmp_path)
    with pytest.raises(CollectError, match="its split is 'train', not 'test'"):
        collect("test", 4, 7, out, T=20, workers=1, progress=False, resume=True)
    assert listing(tmp_path) == before  # no X.h5.parts/manifest.json
    real = C._collect_one
    calls = []
    monkeypatch.setattr(C, "_collect_one", lambda job: (calls.append(job[2]), real(job))[1])
    stats = collect("train", 4, 7, out, T=20, workers=1, progress=False, resume=True)
    assert calls == [3] and stats["collected_now"] == 1 and len(read_dataset(out, images=False)) == 4


def test_resume_of_a_garbage_file_is_one_line_and_writes_nothing(tmp_path):
    out = tmp_path / "g.h5"
    out.write_bytes(b"this is not an HDF5 file\n" * 40)
    before = listing(tmp_path)
    r = subprocess.run(vs("collect", "--split", "train", "--episodes", 2, "--out", out, "--resume"),
                       cwd=ROOT, env=env(), capture_output=True, text=True, timeout=120)
    assert r.returncode == 2
    line = one_line(r.stderr)
    assert "not a readable dataset" in line and "--overwrite" in line and str(out) in line
    assert listing(tmp_path) == before


def test_resume_of_a_corrupt_episode_names_it_and_writes_nothing(three, tmp_path):
    import h5py

    out = tmp_path / "m.h5"
    shutil.copy(three, out)
    with h5py.File(out, "r") as f:
        offset = f["episodes/1/images"].id.get_chunk_info(0).byte_offset  # gzip: corruption is detected
    with open(out, "r+b") as fh:
        fh.seek(offset + 16)
        fh.write(b"\xff" * 64)
    before = listing(tmp_path)
    with pytest.raises(CollectError, match="episode 1 is unreadable"):
        collect("train", 4, 7, out, T=20, workers=1, progress=False, resume=True)
    assert listing(tmp_path) == before


def test_a_directory_as_out_is_refused_before_any_work(tmp_path, monkeypatch):
    import executor.sim.collect as C

    adir = tmp_path / "adir"
    adir.mkdir()
    monkeypatch.setattr(C, "_collect_one", lambda job: pytest.fail("collected before checking --out"))
    for kw in ({"overwrite": True}, {"resume": True}, {}):
        with pytest.raises(CollectError, match="is a directory"):
            collect("train", 2, 0, adir, T=20, workers=1, progress=False, **kw)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["adir"] and not any(adir.iterdir())
