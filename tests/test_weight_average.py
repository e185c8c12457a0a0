"""Weight snapshots in training and their average (`vpc-stack average`, stochastic weight averaging)."""

import json

import pytest
import torch

import vpc
from executor.app.cli import main
from vpc.errors import CheckpointError, ConfigError, RunDirError
from vpc.model.checkpoint import read_checkpoint
from vpc.synthetic import write_synthetic_dataset
from vpc.training.average import average_run, snapshot_epochs, snapshot_path

pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """A tiny run of 3 epochs with a snapshot after each, resumed for a 4th: the resume keeps them."""
    d = tmp_path_factory.mktemp("avg")
    data = write_synthetic_dataset(d / "train.h5", n_episodes=4, T=10, seed=0)
    cfg = vpc.VPCConfig.from_preset("tiny", intention="amortised", layout_weight=1.0)  # with the layout's buffers
    vpc.train(data, d / "run", cfg, epochs=3, snapshot_every=1, progress=False)
    vpc.train(data, d / "run", cfg, epochs=4, snapshot_every=2, resume=True, progress=False)
    return d / "run"


def test_training_keeps_the_snapshots_asked_for_and_the_last_one_is_the_checkpoints_weights(run):
    assert snapshot_epochs(run) == [1, 2, 3, 4]
    last, ck = read_checkpoint(snapshot_path(run, 4)), read_checkpoint(run)
    assert last["optimizer"] is None and last["epoch"] == 4
    assert all(torch.equal(last["model"][k], v) for k, v in ck["model"].items())


def test_the_average_is_the_mean_of_the_parameters_and_keeps_the_newest_buffers(run, tmp_path):
    out = tmp_path / "avg"
    average_run(run, out, last=3)
    avg, snaps = read_checkpoint(out), [read_checkpoint(snapshot_path(run, e)) for e in (2, 3, 4)]
    model = vpc.load(out).model  # plans like any run
    params = {n for n, _ in model.named_parameters()}
    buffers = set(model.state_dict()) - params
    assert buffers  # the layout read-out's fit
    assert avg["averaged_from"]["epochs"] == [2, 3, 4] and avg["epoch"] == 4 and avg["optimizer"] is None
    moved = 0
    for name in params:
        want = sum(s["model"][name] for s in snaps) / 3
        assert torch.allclose(avg["model"][name], want, atol=1e-7), name
        moved += not torch.equal(avg["model"][name], snaps[-1]["model"][name])
    assert moved > 0  # the snapshots differ: the mean is not the last one
    for name in buffers:
        assert torch.equal(avg["model"][name], snaps[-1]["model"][name]), name
    assert json.loads((out / "config.json").read_text()) == json.loads((run / "config.json").read_text())
    average_run(run, tmp_path / "two", epochs=[1, 3])
    assert read_checkpoint(tmp_path / "two")["averaged_from"]["epochs"] == [1, 3]


def test_averaging_refuses_what_it_cannot_average_and_writes_nothing(run, tmp_path, capsys):
    with pytest.raises(RunDirError, match="has no snapshot of epoch\\(s\\) 7; it has 1, 2, 3, 4"):
        average_run(run, tmp_path / "a", epochs=[3, 7])
    with pytest.raises(RunDirError, match="is the run itself"):
        average_run(run, run, last=2)
    with pytest.raises(ConfigError, match="--snapshot-every must be an integer >= 0, not -1"):
        vpc.train(tmp_path / "none.h5", tmp_path / "e", vpc.VPCConfig.from_preset("tiny"), epochs=1, snapshot_every=-1)
    bare = tmp_path / "bare"
    vpc.train(write_synthetic_dataset(tmp_path / "d.h5", n_episodes=4, T=10, seed=1), bare,
              vpc.VPCConfig.from_preset("tiny"), epochs=1, progress=False)
    with pytest.raises(RunDirError, match="no weight snapshots .* train it with --snapshot-every K"):
        average_run(bare, tmp_path / "b", last=1)
    own = snapshot_path(bare, 1)  # the run's own weights, and another run's (other data) beside them
    own.parent.mkdir()
    own.write_bytes((bare / "checkpoint.pt").read_bytes())
    snapshot_path(bare, 2).write_bytes(snapshot_path(run, 1).read_bytes())
    with pytest.raises(CheckpointError, match="another config or training data"):
        average_run(bare, tmp_path / "c", last=2)
    assert not any((tmp_path / n).exists() for n in "abce")
    assert main(["average", "--run", str(run), "--out", str(tmp_path / "cli"), "--last", "2"]) == 0
    assert read_checkpoint(tmp_path / "cli")["averaged_from"]["epochs"] == [3, 4]
    with pytest.raises(SystemExit):
        main(["average", "--run", str(run), "--out", str(tmp_path / "d"), "--last", "0"])
    assert main(["average", "--run", str(bare), "--out", str(tmp_path / "d"), "--snapshots", "5"]) == 2
    assert "has no snapshot of epoch(s) 5" in capsys.readouterr().err and not (tmp_path / "d").exists()
