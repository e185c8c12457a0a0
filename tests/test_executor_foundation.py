"""executor/: verify(), the scripted expert, dataset collection (schema, atomicity, resume, CLI)."""

import json
import os
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest

from executor.sim.collect import CollectError, collect
from executor.sim.verify import verify
from robots.scene import BLOCK_SIZE, COMBOS, Scene

H = BLOCK_SIZE
Q_UP = [1.0, 0.0, 0.0, 0.0]


def tower(order="RGB", base=(0.5, 0.0), offsets=((0, 0), (0, 0))):
    """(3, 7) poses of a tower in the given order, upper blocks shifted by offsets (m)."""
    poses = np.zeros((3, 7))
    x, y = base
    for level, c in enumerate(order):
        i = "RGB".index(c)
        dx, dy = (0, 0) if level == 0 else offsets[level - 1]
        poses[i, :3] = (x + dx, y + dy, H / 2 + level * H)
        poses[i, 3:] = Q_UP
    return poses


def test_verify_positive():
    for goal in COMBOS["test"]:
        out = verify(tower(goal), goal, velocities=np.zeros((3, 6)))
        assert out.success, out.reason
    assert verify(tower("GBR", offsets=((0.01, 0), (0.01, -0.012))), "GBR").success


def test_verify_wrong_order():
    out = verify(tower("RGB"), "RBG")
    assert not out.success and "not on" in out.reason


def test_verify_offset():
    out = verify(tower("RGB", offsets=((0.042, 0.0), (0.042, 0.0))), "RGB")
    assert not out.success and "G not on R: 4.2 cm off" in out.reason


def test_verify_toppled():
    poses = tower("RGB")
    poses[2, 3:] = [np.cos(np.pi / 8), np.sin(np.pi / 8), 0, 0]  # B tilted 45 deg about x
    out = verify(poses, "RGB")
    assert not out.success and "tower fell" in out.reason and "B" in out.reason


def test_verify_fallen_to_table():
    poses = tower("RGB")
    poses[2, :3] = (0.6, 0.1, H / 2)
    out = verify(poses, "RGB")
    assert not out.success and "B not on G: on the table" in out.reason


def test_verify_still_moving():
    v = np.zeros((3, 6))
    v[1, 0] = 0.05
    out = verify(tower("RGB"), "RGB", velocities=v)
    assert not out.success and "still moving" in out.reason and "G" in out.reason


def test_verify_bad_input():
    with pytest.raises(ValueError, match="unknown goal"):
        verify(tower(), "RGX")
    with pytest.raises(ValueError, match="finite"):
        verify(np.full((3, 7), np.nan), "RGB")


@pytest.fixture(scope="module")
def expert():
    from executor.sim.expert import Expert

    return Expert()


@pytest.mark.parametrize("goal", COMBOS["test"])
def test_expert_stacks_each_combo(expert, goal):
    from executor.sim.expert import stored_ticks

    scene = Scene.sample("test", seed=100 + COMBOS["test"].index(goal))
    demo = expert.run(scene, goal)
    assert demo.outcome.success, demo.outcome.reason
    ep = demo.downsample(50)
    # the first 5 stored steps hold still at home; the episode ends at home
    from robots import panda

    assert np.abs(ep["joints"][:5] - panda.home()).max() < 1e-3
    assert np.abs(ep["joints"][-1, :7] - panda.home()[:7]).max() < 0.02
    assert np.abs(ep["images"][:5].astype(int) - ep["images"][0].astype(int)).max() <= 2
    # the blocks really moved (no teleport: continuous trajectories)
    steps = np.linalg.norm(np.diff(demo.blocks[:, :, :3], axis=0), axis=-1)
    assert steps.max() < 0.05
    assert len(stored_ticks(50)) == 50


def read_split(path):
    with h5py.File(path, "r") as f:
        attrs = dict(f.attrs)
        eps = {k: {n: g[n][()] for n in g} | {"attrs": dict(g.attrs)} for k, g in f["episodes"].items()}
    return attrs, eps


@pytest.fixture(scope="module")
def small_split(tmp_path_factory):
    d = tmp_path_factory.mktemp("data")
    out = d / "new" / "t.h5"  # a directory that does not exist yet, as data/ in a fresh clone
    stats = collect("test", 3, 7, out, T=20, workers=1, progress=False)
    return out, stats


def test_goals_per_scene_shows_each_scene_with_different_goals_and_keeps_the_one_goal_files_episodes(tmp_path):
    from executor.sim.collect import episode_scene_goal

    # the mapping: K = 1 is today's (scene i, goal combos[i % 4]); K = 2's even episodes are K = 1's
    one = [episode_scene_goal("train", 0, i, 0) for i in range(4)]
    two = [episode_scene_goal("train", 0, i, 0, goals_per_scene=2) for i in range(8)]
    assert [g for _, g in one] == ["RGB", "RBG", "GRB", "GBR"]
    for s in range(4):
        assert np.array_equal(two[2 * s][0].cells, one[s][0].cells) and two[2 * s][1] == one[s][1]
        assert np.array_equal(two[2 * s + 1][0].cells, two[2 * s][0].cells) and two[2 * s + 1][1] != two[2 * s][1]
    # the file: one scene, two goals, the setting recorded; a resume with another K is refused
    out = tmp_path / "pairs.h5"
    collect("train", 2, 0, out, T=20, workers=1, progress=False, goals_per_scene=2)
    attrs, eps = read_split(out)
    assert attrs["goals_per_scene"] == 2
    assert eps["0"]["attrs"]["goal"] != eps["1"]["attrs"]["goal"]
    assert np.array_equal(eps["0"]["blocks"][0], eps["1"]["blocks"][0])
    with pytest.raises(CollectError, match="goals_per_scene is 2, not 1; resume with --goals-per-scene 2"):
        collect("train", 4, 0, out, T=20, workers=1, progress=False, resume=True)
    with pytest.raises(CollectError, match="--goals-per-scene must be an integer from 1 to 4"):
        collect("train", 4, 0, tmp_path / "x.h5", workers=1, progress=False, goals_per_scene=5)


def test_collect_creates_a_missing_output_directory(small_split):
    out, stats = small_split
    assert out.is_file() and stats["episodes"] == 3


def test_dataset_schema(small_split):
    out, stats = small_split
    attrs, eps = read_split(out)
    for k in ("version", "split", "seed", "grid_n", "T", "dt", "image_size", "joint_names",
              "joint_ranges", "combos"):
        assert k in attrs
    assert attrs["split"] == "test" and attrs["grid_n"] == 8 and attrs["T"] == 20
    assert list(attrs["joint_names"])[-1] == "gripper" and attrs["joint_ranges"].shape == (8, 2)
    assert sorted(eps, key=int) == ["0", "1", "2"]
    for i, (k, e) in enumerate(sorted(eps.items(), key=lambda kv: int(kv[0]))):
        assert e["images"].shape == (20, 64, 64, 3) and e["images"].dtype == np.uint8
        assert e["joints"].shape == (20, 8) and e["joints"].dtype == np.float32
        assert e["blocks"].shape == (20, 3, 7) and e["blocks"].dtype == np.float32
        assert e["attrs"]["goal"] == COMBOS["test"][i]
        assert e["attrs"]["cells"].shape == (3, 2) and bool(e["attrs"]["success"])
        assert verify(e["blocks"][-1], e["attrs"]["goal"]).success
    assert not Path(str(out) + ".parts").exists() and not Path(str(out) + ".tmp").exists()


def test_parallel_equals_serial(tmp_path, small_split):
    out, _ = small_split
    par = tmp_path / "p.h5"
    collect("test", 3, 7, par, T=20, workers=2, progress=False)
    _, a = read_split(out)
    _, b = read_split(par)
    for k in a:
        for n in ("images", "joints", "blocks"):
            assert np.array_equal(a[k][n], b[k][n]), (k, n)


def test_resume_after_interruption(tmp_path, small_split, monkeypatch):
    out, _ = small_split
    target = tmp_path / "r.h5"
    import executor.sim.collect as C

    real = C._collect_one
    calls = []

    def flaky(job):
        if job[2] == 2:
            raise KeyboardInterrupt
        calls.append(job[2])
        return real(job)

    monkeypatch.setattr(C, "_collect_one", flaky)
    with pytest.raises(KeyboardInterrupt):
        collect("test", 3, 7, target, T=20, workers=1, progress=False)
    assert not target.exists() and Path(str(target) + ".parts").exists()
    with pytest.raises(CollectError, match="interrupted"):
        collect("test", 3, 7, target, T=20, workers=1, progress=False)
    monkeypatch.setattr(C, "_collect_one", lambda job: (calls.append(job[2]), real(job))[1])
    stats = collect("test", 3, 7, target, T=20, workers=1, progress=False, resume=True)
    assert calls == [0, 1, 2] and stats["collected_now"] == 1  # no episode collected twice
    _, a = read_split(out)
    _, b = read_split(target)
    assert sorted(a) == sorted(b)
    assert all(np.array_equal(a[k]["joints"], b[k]["joints"]) for k in a)
    # --resume on a finished file extends it
    stats = collect("test", 4, 7, target, T=20, workers=1, progress=False, resume=True)
    assert stats["collected_now"] == 1 and len(read_split(target)[1]) == 4


def run_cli(*args, cwd):
    env = dict(os.environ, MUJOCO_GL="egl")
    return subprocess.run([sys.executable, "-m", "executor.app.cli", *args], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=120)


def test_collect_cli_bad_input(tmp_path, small_split):
    out, _ = small_split
    cases = [
        (["--split", "val", "--episodes", "2", "--out", str(tmp_path / "a.h5")], "unknown split"),
        (["--split", "test", "--episodes", "0", "--out", str(tmp_path / "a.h5")], "at least 1"),
        (["--split", "test", "--episodes", "2", "--out", str(out)], "--resume"),
        (["--split", "test", "--episodes", "2", "--out", str(out / "no" / "a.h5")], "is not a directory"),
    ]
    if os.geteuid() != 0:
        ro = tmp_path / "ro"
        ro.mkdir()
        ro.chmod(0o500)
        cases.append((["--split", "test", "--episodes", "2", "--out", str(ro / "a.h5")], "not writable"))
    before = sorted(p.name for p in tmp_path.rglob("*"))
    for args, msg in cases:
        r = run_cli("collect", *args, cwd=Path(__file__).resolve().parents[1])
        assert r.returncode == 2, (args, r.stderr)
        lines = [ln for ln in r.stderr.strip().splitlines() if ln.strip()]
        assert len(lines) == 1 and msg in lines[0], (args, r.stderr)
    assert sorted(p.name for p in tmp_path.rglob("*")) == before  # nothing written


def test_collect_unwritable_directory(tmp_path, monkeypatch):
    real_open = os.open

    def no_write(path, *a, **k):  # a directory in which no file can be created (root passes os.access)
        if "write-probe" in str(path):
            raise PermissionError(13, "Permission denied", str(path))
        return real_open(path, *a, **k)

    monkeypatch.setattr(os, "open", no_write)
    with pytest.raises(CollectError, match="not writable"):
        collect("test", 1, 0, tmp_path / "x.h5", progress=False)
    assert list(tmp_path.iterdir()) == []
