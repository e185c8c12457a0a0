"""train, datasets and checkpoints under faults and bad input (issue 13, items 3, 7, 9-13; issue 28,
items 4, 5, 12, 13 and 16)."""

import argparse
import json
import math
import os
import pickle
import re
import shutil
import subprocess
import sys
import warnings
from pathlib import Path

import h5py
import pytest

import vpc
from vpc.model.checkpoint import read_checkpoint
from vpc.cli import add_train_parser
from vpc.data import read_dataset
from vpc.errors import CheckpointError, ConfigError, DatasetError, RunDirError
from vpc.synthetic import write_synthetic_dataset

pytestmark = pytest.mark.usefixtures("one_torch_thread")
ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    return write_synthetic_dataset(tmp_path_factory.mktemp("data") / "train.h5", n_episodes=4, T=10, seed=0)


def cli(*argv):
    p = argparse.ArgumentParser(prog="vpc-stack")
    add_train_parser(p.add_subparsers(dest="command", required=True))
    args = p.parse_args(["train", "--no-progress", *map(str, argv)])
    return args.func(args)


def tiny(**kw):
    return vpc.VPCConfig.from_preset("tiny", **{"batch_size": 2, "intention": "free", **kw})


def epochs_of(run):
    return [json.loads(line)["epoch"] for line in (run / "metrics.jsonl").read_text().splitlines()]


def damaged_copies(src, dst):
    """Copies of ``src`` with 64 bytes overwritten at every ~1000th offset (same size)."""
    data = src.read_bytes()
    for off in range(0, len(data), 997):
        b = bytearray(data)
        b[off : off + 64] = bytes((i * 37 + 11) % 256 for i in range(64))
        dst.write_bytes(bytes(b))
        yield off


def test_a_damaged_dataset_is_one_error_naming_the_file(dataset, tmp_path):
    """Item 3: h5py raises OSError, RuntimeError or KeyError depending on where the bytes land."""
    mid = tmp_path / "mid.h5"
    refused, episode_level = 0, None
    for off in damaged_copies(dataset, mid):
        try:
            read_dataset(mid)
        except DatasetError as e:
            assert str(mid) in str(e) and "\n" not in str(e), (off, e)
            refused += 1
            if "episode" in str(e) and episode_level is None:
                episode_level = off
    assert refused >= 5 and episode_level is not None
    for _ in damaged_copies(dataset, mid):  # the CLI: exit 2, one line naming file and episode
        if _ == episode_level:
            break
    r = subprocess.run([sys.executable, "-m", "executor.app.cli", "train", "--data", str(mid), "--preset", "tiny",
                        "--epochs", "1", "--out", str(tmp_path / "run"), "--threads", "1"],
                       cwd=ROOT, env=dict(os.environ, OMP_NUM_THREADS="1"), capture_output=True, text=True,
                       timeout=120)
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(lines) == 1, r.stderr
    assert "error:" in lines[0] and str(mid) in lines[0] and "episode" in lines[0]
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize("flag", ["--checkpoint-every", "--threads", "--batch-size", "--epochs"])
def test_zero_counts_are_refused_and_write_nothing(dataset, tmp_path, flag):
    """Item 7."""
    argv = {"--data": dataset, "--preset": "tiny", "--epochs": 1, "--out": tmp_path / "run", flag: 0}
    with pytest.raises(ConfigError, match=f"{flag} must be an integer >= 1, not 0"):
        cli(*[x for kv in argv.items() for x in kv])
    assert not (tmp_path / "run").exists()


def kill_at_write(monkeypatch, n):
    """Raise KeyboardInterrupt (a kill) at the n-th write of the checkpoint or the metrics."""
    import vpc.training.loop as T
    calls = []

    def wrap(real):
        def f(*a, **kw):
            calls.append(Path(a[0]).name)
            if len(calls) == n:
                raise KeyboardInterrupt
            return real(*a, **kw)
        return f

    monkeypatch.setattr(T, "save_checkpoint", wrap(T.save_checkpoint))
    monkeypatch.setattr(T, "atomic_write_text", wrap(T.atomic_write_text))
    return calls


@pytest.mark.parametrize("n", [3, 4])
def test_a_kill_between_checkpoint_and_metrics_loses_no_row(dataset, tmp_path, monkeypatch, n):
    """Item 9: epoch 1 writes twice (checkpoint, metrics); the kill lands on epoch 2's first
    (n=3) or second (n=4) write, i.e. before or between them."""
    run = tmp_path / "run"
    with monkeypatch.context() as m:
        kill_at_write(m, n)
        with pytest.raises(KeyboardInterrupt):
            vpc.train(dataset, run, tiny(), epochs=3, progress=False)
    vpc.train(dataset, run, tiny(), epochs=3, resume=True, progress=False)
    assert epochs_of(run) == [1, 2, 3] and read_checkpoint(run)["epoch"] == 3


def test_stale_temporary_files_are_removed_and_saves_are_fsynced(dataset, tmp_path, monkeypatch):
    """Item 10: a kill during a save leaves checkpoint.pt.<pid>.tmp; the next start removes it."""
    run = tmp_path / "run"
    vpc.train(dataset, run, tiny(), epochs=1, progress=False)
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True,
                          text=True).stdout.strip()
    stale = [run / f"checkpoint.pt.{dead}.tmp", run / f"metrics.jsonl.{dead}.tmp"]
    for p in stale:
        p.write_bytes(b"half a file")
    mine = run / f"other.{os.getpid()}.tmp"  # a live process's file stays
    mine.write_bytes(b"")
    synced = []
    real = os.fsync
    monkeypatch.setattr(os, "fsync", lambda fd: (synced.append(os.readlink(f"/proc/self/fd/{fd}")), real(fd))[1])
    vpc.train(dataset, run, tiny(), epochs=2, resume=True, progress=False)
    assert not any(p.exists() for p in stale) and mine.exists()
    assert any(".tmp" in s and "checkpoint.pt" in s for s in synced), synced


def test_training_on_a_test_split_warns(tmp_path, capsys):
    """Item 11 (train)."""
    test = write_synthetic_dataset(tmp_path / "test.h5", n_episodes=2, T=10, split="test")
    assert cli("--data", test, "--preset", "tiny", "--epochs", 1, "--out", tmp_path / "run", "--batch-size", 2) == 0
    err = capsys.readouterr().err
    assert "warning:" in err and "test split" in err


def test_a_garbage_checkpoint_is_one_line_naming_the_file_and_the_fix(tmp_path):
    """Item 12: torch's message is 6 lines of advice (weights_only=False, file an issue)."""
    (tmp_path / "garbage.pt").write_bytes(b"garbage" * 100)
    with open(tmp_path / "pickled.pt", "wb") as f:
        pickle.dump({"a": object}, f, protocol=4)  # torch also warns about the protocol
    (tmp_path / "zero.pt").write_bytes(b"")
    for name in ("garbage.pt", "pickled.pt", "zero.pt"):
        with pytest.raises(CheckpointError) as e:
            read_checkpoint(tmp_path / name)
        msg = str(e.value)
        assert "\n" not in msg and str(tmp_path / name) in msg and "retrain" in msg, msg
        assert "weights_only" not in msg and "issue" not in msg, msg
    r = subprocess.run([sys.executable, "-m", "executor.app.cli", "plan", "--run", str(tmp_path / "pickled.pt"),
                        "--data", "x.h5", "--episode", "0", "--out", str(tmp_path / "p.npz")],
                       cwd=ROOT, env=dict(os.environ, OMP_NUM_THREADS="1"), capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, r.stderr


def test_resume_with_fewer_epochs_than_the_run_has(dataset, tmp_path, capsys):
    """Item 13: --epochs is the total."""
    run = tmp_path / "run"
    cli("--data", dataset, "--preset", "tiny", "--epochs", 3, "--out", run, "--batch-size", 2)
    before = {p.name: p.read_bytes() for p in run.iterdir()}
    with pytest.raises(RunDirError, match=r"already has 3 epochs.*--epochs is the total.*--epochs 5 to train 2 more"):
        cli("--data", dataset, "--preset", "tiny", "--epochs", 2, "--out", run, "--batch-size", 2, "--resume")
    capsys.readouterr()
    assert cli("--data", dataset, "--preset", "tiny", "--epochs", 3, "--out", run, "--batch-size", 2, "--resume") == 0
    err = capsys.readouterr().err
    assert "nothing to train" in err and "already has 3 epochs" in err
    assert {p.name: p.read_bytes() for p in run.iterdir()} == before


def _nudge_joints(src: Path, dst: Path, episode: str, delta: float) -> Path:
    """A copy of ``src`` with one joint value of ``episode`` moved by ``delta``."""
    import shutil
    shutil.copy(src, dst)
    with h5py.File(dst, "r+") as f:
        q = f["episodes"][episode]["joints"]
        v = q[()]
        v[3, 1] = v[3, 1] + delta
        q[...] = v
    return dst


def test_float_noise_in_the_joints_is_the_same_data_a_real_change_is_not(dataset, tmp_path):
    """Two collections of the same episodes may differ in the last bit of a float32 joint."""
    a = read_dataset(dataset, images=False).fingerprint
    noisy = read_dataset(_nudge_joints(dataset, tmp_path / "n.h5", "0", 2e-7), images=False).fingerprint
    moved = read_dataset(_nudge_joints(dataset, tmp_path / "m.h5", "0", 0.01), images=False).fingerprint
    assert noisy.fields["joints_sha256"] != a.fields["joints_sha256"]
    assert a.diff(noisy, "episodes") == [] and a.same_episodes(noisy)
    assert [d.split(":")[0] for d in a.diff(moved, "episodes")] == ["joints_moments"]
    assert vpc.data.not_held_out(a, noisy) == "it is the run's own training data"


def test_resume_of_a_checkpoint_without_joint_moments_needs_the_same_joints(dataset, tmp_path):
    """A checkpoint without joint moments cannot tell float noise from a change: it resumes on
    joints of the same hash, and a recollection whose hash differs is refused, nothing written."""
    import torch
    run = tmp_path / "run"
    cli("--data", dataset, "--preset", "tiny", "--epochs", 1, "--out", run, "--batch-size", 2)
    ck_path = run / "checkpoint.pt"
    ck = torch.load(ck_path, weights_only=False)
    del ck["fingerprint"]["fields"]["joints_moments"]
    torch.save(ck, ck_path)
    noisy = _nudge_joints(dataset, tmp_path / "n.h5", "0", 2e-7)
    before = {p.name: p.read_bytes() for p in run.iterdir()}
    with pytest.raises(RunDirError, match="other data.*joints_sha256.*no joint moments"):
        cli("--data", noisy, "--preset", "tiny", "--epochs", 2, "--out", run, "--batch-size", 2, "--resume")
    assert {p.name: p.read_bytes() for p in run.iterdir()} == before
    assert cli("--data", dataset, "--preset", "tiny", "--epochs", 2, "--out", run, "--batch-size", 2, "--resume") == 0
    assert read_checkpoint(ck_path)["epoch"] == 2
    # the new checkpoint carries the moments: float noise resumes, a real change does not
    assert cli("--data", noisy, "--preset", "tiny", "--epochs", 3, "--out", run, "--batch-size", 2, "--resume") == 0
    moved = _nudge_joints(dataset, tmp_path / "m.h5", "0", 0.01)
    with pytest.raises(RunDirError, match="other data.*joints_moments"):
        cli("--data", moved, "--preset", "tiny", "--epochs", 4, "--out", run, "--batch-size", 2, "--resume")


# ------------------------------------------------------------------ issue 28: bad config values and data

def test_a_negative_kl_weight_is_refused_when_training(dataset, tmp_path):
    """Issue 28, item 4: --beta -1 trained a run that every later plan refused."""
    with pytest.raises(ConfigError, match=r"--beta must be a number >= 0, not -1.0 \(the KL weight"):
        cli("--data", dataset, "--preset", "tiny", "--epochs", 1, "--out", tmp_path / "run", "--beta", -1)
    with pytest.raises(ConfigError, match=r"need beta >= 0, not -1e-05 \(the KL weight"):
        vpc.VPCConfig.from_preset("tiny", beta=-1e-5)
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize("item", ["lr=-1", "weight_decay=-1", "grad_clip=-1", "lr=NaN", "batch_size=2.5"])
def test_bad_recipe_values_are_refused_when_the_config_is_built(dataset, tmp_path, item):
    """Item 5: they trained silently (exit 0)."""
    with pytest.raises(ConfigError, match=rf"--set {re.escape(item)}: .*{item.split('=')[0]}"):
        cli("--data", dataset, "--preset", "tiny", "--epochs", 1, "--out", tmp_path / "run", "--set", item)
    assert not (tmp_path / "run").exists()


def test_every_numeric_config_field_has_a_range_checked_when_built():
    """Item 5: each numeric field of VPCConfig has a RANGES entry; a value below it, above it
    or NaN (in one entry of a tuple field) is a ConfigError naming the field."""
    from vpc.config import RANGES

    numeric = [f.name for f in vpc.config.FIELDS if f.type not in ("str", "bool")]
    assert sorted(numeric) == sorted(RANGES)
    base = vpc.VPCConfig.from_preset("tiny").with_data(4, 10, [[0.0, 1.0]] * 8, [0.01] * 8).to_dict()
    for name in numeric:
        rng = RANGES[name]
        bad = [math.nan] + ([rng.lo if rng.open_lo else rng.lo - 1] if rng.lo > -math.inf else [])
        bad += [rng.hi + 1] if rng.hi < math.inf else []
        for x in bad:
            value = x
            if isinstance(base[name], list):  # one bad entry
                value = [[x, 1.0] if name == "motor_range" else x, *base[name][1:]]
            with pytest.raises(ConfigError, match=name):
                vpc.VPCConfig.from_dict({**base, name: value})
    vpc.VPCConfig.from_dict(base)  # the base itself is valid


def _edited(src: Path, dst: Path, edit) -> Path:
    """A copy of ``src`` with ``edit(h5py.File)`` applied."""
    shutil.copy(src, dst)
    with h5py.File(dst, "r+") as f:
        edit(f)
    return dst


def _set_value(f, episode: str, key: str, index: tuple, value: float) -> None:
    v = f["episodes"][episode][key][()]
    v[index] = value
    f["episodes"][episode][key][...] = v


def test_a_dataset_of_another_layout_version_is_refused(dataset, tmp_path):
    """Item 12: a file with version=99 was trained on and planned from silently."""
    v99 = _edited(dataset, tmp_path / "v99.h5", lambda f: f.attrs.__setitem__("version", 99))
    for images in (True, False):  # training and the fingerprint check of plan/eval
        with pytest.raises(DatasetError, match=rf"{v99} has layout version 99, but this code reads version 1; re-collect"):
            read_dataset(v99, images=images)
    with pytest.raises(DatasetError, match="layout version 99"):
        cli("--data", v99, "--preset", "tiny", "--epochs", 1, "--out", tmp_path / "run")
    assert not (tmp_path / "run").exists()
    none = _edited(dataset, tmp_path / "none.h5", lambda f: f.attrs.__delitem__("version"))
    with pytest.raises(DatasetError, match="lacks root attribute.*version"):
        read_dataset(none)
    from executor.sim.collect import DATASET_VERSION

    assert DATASET_VERSION in vpc.data.DATASET_VERSIONS  # what the collector writes is read


def test_non_finite_block_poses_are_refused_when_read(dataset, tmp_path):
    """Item 13: training ended in 'non-finite loss ... lower the learning rate' and left config.json."""
    nan = _edited(dataset, tmp_path / "nan.h5", lambda f: _set_value(f, "2", "blocks", (4, 1, 0), math.nan))
    with pytest.raises(DatasetError, match=r"non-finite 'blocks' values \(block poses\) in episode\(s\) 2; re-collect"):
        read_dataset(nan, images=False)
    with pytest.raises(DatasetError, match="'blocks'.*episode"):
        cli("--data", nan, "--preset", "tiny", "--epochs", 1, "--out", tmp_path / "run")
    assert not (tmp_path / "run").exists()


def test_joints_outside_the_file_s_ranges_are_refused_when_read(dataset, tmp_path):
    """Item 16: joints of 1000 rad (outside the file's joint_ranges) trained and planned silently."""
    far = _edited(dataset, tmp_path / "far.h5", lambda f: _set_value(f, "1", "joints", (3, 0), 1000.0))
    with pytest.raises(DatasetError, match=r"'joints' outside the file's joint_ranges in episode\(s\) 1 "
                                           r"\(episode 1, step 3: panda_joint1 = 1000"):
        read_dataset(far, images=False)
    with h5py.File(dataset) as f:
        lo, hi = f.attrs["joint_ranges"][7]
    near = vpc.data.JOINT_RANGE_SLACK * (hi - lo) / 2  # a simulated gripper's overshoot is data
    read_dataset(_edited(dataset, tmp_path / "near.h5", lambda f: _set_value(f, "1", "joints", (3, 7), hi + near)))
    with pytest.raises(DatasetError, match="joint_ranges in episode"):
        cli("--data", far, "--preset", "tiny", "--epochs", 1, "--out", tmp_path / "run")
    assert not (tmp_path / "run").exists()


def test_training_on_episodes_marked_unsuccessful_warns(dataset, tmp_path, capsys):
    """Item 16: episodes marked success=False were trained on without a word."""
    failed = _edited(dataset, tmp_path / "failed.h5",
                     lambda f: f["episodes"]["3"].attrs.__setitem__("success", False))
    with pytest.warns(RuntimeWarning, match=r"1 of 4 episode\(s\) are marked unsuccessful \(success=False: episode\(s\) 3\)"):
        vpc.train(failed, tmp_path / "run", tiny(), epochs=1, progress=False)
    assert cli("--data", failed, "--preset", "tiny", "--epochs", 1, "--out", tmp_path / "run2", "--batch-size", 2) == 0
    err = capsys.readouterr().err
    assert "vpc-stack train: warning: dataset" in err and "marked unsuccessful" in err, err
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # successful episodes: no warning
        vpc.train(dataset, tmp_path / "run3", tiny(), epochs=1, progress=False)
