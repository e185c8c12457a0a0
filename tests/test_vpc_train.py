"""Training, resume, non-finite losses, the `train` command line and `vpc.load`."""

import argparse
import json
import warnings

import pytest
import torch

import vpc
from vpc.config import PAPER_RECIPE
from vpc.model.checkpoint import read_checkpoint
from vpc.cli import add_train_parser
from vpc.errors import CheckpointError, ConfigError, DatasetError, NonFiniteLossError, RunDirError
from vpc.model.network import Losses, VPCNetwork
from vpc.synthetic import write_synthetic_dataset


pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    return write_synthetic_dataset(tmp_path_factory.mktemp("data") / "train.h5", n_episodes=4, T=10, seed=0)


def parser():
    p = argparse.ArgumentParser(prog="vpc-stack")
    add_train_parser(p.add_subparsers(dest="command", required=True))
    return p


def cli(*argv):
    args = parser().parse_args(["train", "--no-progress", "--threads", "1", *map(str, argv)])
    return args.func(args)


def snapshot(run):
    return {p.name: p.read_bytes() for p in sorted(run.iterdir())}


def tiny(**kw):
    return vpc.VPCConfig.from_preset("tiny", **{"batch_size": 2, "intention": "free", **kw})


def test_training_halves_the_loss(dataset, tmp_path):
    """Tiny preset, 4 synthetic episodes, 16 epochs x 2 updates; lr 2e-3 (4x the paper's, so that
    it fits a unit test; the slow test below uses the paper's)."""
    result = vpc.train(dataset, tmp_path / "run", tiny(**{**PAPER_RECIPE, "lr": 2e-3}), epochs=16, progress=False)
    losses = [m["loss"] for m in result.metrics]
    assert losses[-1] <= 0.5 * losses[0], losses


def test_the_default_recipe_learns_the_motor_term(dataset, tmp_path):
    """The default recipe (motor weight, layout read-out, AdamW, lr 2e-3 with warm-up): the motor
    loss and the layout read-out's loss fall within 16 epochs x 2 updates (warm-up shortened to 4)."""
    result = vpc.train(dataset, tmp_path / "run", tiny(warmup_updates=4), epochs=16, progress=False)
    motor = [m["motor"] for m in result.metrics]
    layout = [m["layout"] for m in result.metrics]
    assert motor[-1] <= 0.7 * motor[0], motor
    assert layout[-1] <= 0.7 * layout[0], layout


@pytest.mark.slow
def test_training_halves_the_loss_with_the_paper_hyperparameters(dataset, tmp_path):
    result = vpc.train(dataset, tmp_path / "run", tiny(**PAPER_RECIPE), epochs=40, progress=False)
    losses = [m["loss"] for m in result.metrics]
    assert losses[-1] <= 0.5 * losses[0], losses


def test_run_directory_contents(dataset, tmp_path):
    run = tmp_path / "run"
    assert cli("--data", dataset, "--preset", "tiny", "--epochs", 2, "--out", run, "--batch-size", 2,
               "--no-background-memory", "--deterministic", "--seed", 3, "--paper-training") == 0
    assert sorted(p.name for p in run.iterdir()) == ["checkpoint.pt", "config.json", "metrics.jsonl"]
    cfg = json.loads((run / "config.json").read_text())
    assert cfg["background_memory"] is False and cfg["stochastic"] is False and cfg["preset"] == "tiny"
    assert cfg["motor_weight"] == 1.0 and cfg["layout_weight"] == 0.0 and cfg["optimizer"] == "adam"
    assert cfg["n_sequences"] == 4 and cfg["seq_len"] == 10 and len(cfg["motor_range"]) == 8
    rows = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    assert [r["epoch"] for r in rows] == [1, 2]
    for r in rows:
        assert {"epoch", "loss", "vision", "motor", "kl", "seconds"} <= set(r)
        assert r["loss"] == pytest.approx(r["vision"] + r["motor"] + 1e-5 * r["kl"], rel=1e-5)
    ck = read_checkpoint(run)
    assert ck["epoch"] == 2 and ck["seed"] == 3 and ck["optimizer"] is not None
    assert ck["fingerprint"]["fields"]["n_episodes"] == 4


def test_resume_gives_the_same_weights_as_one_run(dataset, tmp_path):
    one, two = tmp_path / "one", tmp_path / "two"
    cli("--data", dataset, "--preset", "tiny", "--epochs", 4, "--out", one, "--batch-size", 2)
    cli("--data", dataset, "--preset", "tiny", "--epochs", 2, "--out", two, "--batch-size", 2)
    assert read_checkpoint(two)["epoch"] == 2
    cli("--data", dataset, "--preset", "tiny", "--epochs", 4, "--out", two, "--batch-size", 2, "--resume")
    a, b = read_checkpoint(one), read_checkpoint(two)
    assert b["epoch"] == 4
    assert a["model"].keys() == b["model"].keys()
    for k in a["model"]:
        assert torch.equal(a["model"][k], b["model"][k]), k
    for sa, sb in zip(a["optimizer"]["state"].values(), b["optimizer"]["state"].values()):
        assert torch.equal(sa["exp_avg"], sb["exp_avg"]) and torch.equal(sa["exp_avg_sq"], sb["exp_avg_sq"])
    la = [json.loads(x)["loss"] for x in (one / "metrics.jsonl").read_text().splitlines()]
    lb = [json.loads(x)["loss"] for x in (two / "metrics.jsonl").read_text().splitlines()]
    assert la == lb and len(la) == 4
    # and a different seed does give different weights (the test can fail)
    three = tmp_path / "three"
    cli("--data", dataset, "--preset", "tiny", "--epochs", 4, "--out", three, "--batch-size", 2, "--seed", 1)
    c = read_checkpoint(three)
    assert not torch.equal(a["model"]["motor_head.net.3.weight"], c["model"]["motor_head.net.3.weight"])


def test_resume_and_branch_start_from_the_runs_own_config(dataset, tmp_path):
    """--resume continues under the config the run was trained with: no need to repeat --preset,
    --batch-size or --set; a flag that is given must agree with the run (else one error that
    names the field and the fix, and nothing is written). --branch-from starts from the
    source's config, with the flags given on top."""
    run = tmp_path / "run"
    cli("--data", dataset, "--preset", "tiny", "--epochs", 1, "--out", run, "--batch-size", 2,
        "--set", "lr=1e-4", "--set", "memory_init=grey")
    cli("--data", dataset, "--epochs", 2, "--out", run, "--resume")
    ck = read_checkpoint(run)
    assert ck["epoch"] == 2
    assert (ck["config"]["preset"], ck["config"]["batch_size"], ck["config"]["lr"], ck["config"]["memory_init"]) == (
        "tiny", 2, 1e-4, "grey")
    cli("--data", dataset, "--epochs", 3, "--out", run, "--resume", "--preset", "tiny", "--set", "lr=1e-4")  # agrees
    assert read_checkpoint(run)["epoch"] == 3
    before = snapshot(run)
    with pytest.raises(RunDirError, match=r"another config \(lr: 0.0001 vs 0.001.*--branch-from"):
        cli("--data", dataset, "--epochs", 4, "--out", run, "--resume", "--set", "lr=1e-3")
    assert snapshot(run) == before
    # a branch starts from the source's config too: only what its flags change changes
    br = tmp_path / "br"
    cli("--data", dataset, "--epochs", 3, "--out", br, "--branch-from", run, "--set", "memory_init=observed")
    ck = read_checkpoint(br)
    assert (ck["config"]["preset"], ck["config"]["batch_size"], ck["config"]["lr"], ck["config"]["memory_init"]) == (
        "tiny", 2, 1e-4, "observed")
    assert json.loads((br / "branch.json").read_text())["config_changes"] == ['memory_init: "grey" vs "observed"']
    (br / "config.json").write_text("{not json")
    with pytest.raises(RunDirError, match="config.json is not a readable run config.*git show"):
        cli("--data", dataset, "--epochs", 4, "--out", br, "--resume")


def test_a_branch_continues_the_source_under_a_changed_config(dataset, tmp_path):
    """--branch-from: the branch starts from the source's weights, optimiser state, epoch and
    history, trains under the new config, and leaves the source untouched; a branch whose
    change alters the parameters, or into an existing run, is refused and writes nothing."""
    src, br = tmp_path / "src", tmp_path / "br"
    cli("--data", dataset, "--preset", "tiny", "--epochs", 2, "--out", src, "--batch-size", 2)
    before = snapshot(src)
    cli("--data", dataset, "--preset", "tiny", "--epochs", 2, "--out", br, "--batch-size", 2,
        "--branch-from", src, "--set", "memory_init=grey", "--set", "lr=1e-4")
    a, b = read_checkpoint(src), read_checkpoint(br)  # 0 epochs to add: the branch is the source's state
    assert b["epoch"] == 2 and b["config"]["memory_init"] == "grey" and b["config"]["lr"] == 1e-4
    for k in a["model"]:
        assert torch.equal(a["model"][k], b["model"][k]), k
    info = json.loads((br / "branch.json").read_text())
    assert info["from"] == str(src) and info["epoch"] == 2
    assert info["config_changes"] == ['memory_init: "observed" vs "grey"', "lr: 0.002 vs 0.0001"]
    cli("--data", dataset, "--preset", "tiny", "--epochs", 3, "--out", br, "--batch-size", 2,
        "--resume", "--set", "memory_init=grey", "--set", "lr=1e-4")
    b = read_checkpoint(br)
    assert b["epoch"] == 3 and not torch.equal(a["model"]["motor_head.net.3.weight"], b["model"]["motor_head.net.3.weight"])
    assert [g["base_lr"] for g in b["optimizer"]["param_groups"] if g["name"] == "weights"] == [1e-4]
    rows = [json.loads(x) for x in (br / "metrics.jsonl").read_text().splitlines()]
    assert [r["epoch"] for r in rows] == [1, 2, 3]
    assert rows[:2] == [json.loads(x) for x in (src / "metrics.jsonl").read_text().splitlines()]
    assert snapshot(src) == before
    with pytest.raises(RunDirError, match="changes the network's parameters"):
        cli("--data", dataset, "--preset", "tiny", "--epochs", 3, "--out", tmp_path / "b2", "--batch-size", 2,
            "--branch-from", src, "--s0-dim", 3)
    with pytest.raises(RunDirError, match="already holds a trained run"):
        cli("--data", dataset, "--preset", "tiny", "--epochs", 3, "--out", br, "--batch-size", 2, "--branch-from", src)
    with pytest.raises(RunDirError, match="drop --resume"):
        cli("--data", dataset, "--preset", "tiny", "--epochs", 3, "--out", tmp_path / "b3", "--batch-size", 2,
            "--branch-from", src, "--resume")
    assert not (tmp_path / "b2").exists() and not (tmp_path / "b3").exists()


def test_non_finite_loss_stops_and_keeps_the_last_good_checkpoint(dataset, tmp_path, monkeypatch):
    run = tmp_path / "run"
    vpc.train(dataset, run, tiny(), epochs=1, progress=False)
    before = snapshot(run)
    calls = {"n": 0}
    forward = VPCNetwork.forward

    def poisoned(self, *a, **kw):
        out = forward(self, *a, **kw)
        calls["n"] += 1
        if calls["n"] == 2:  # the resumed run's first epoch (epoch 2), second batch
            return Losses(out.loss * float("nan"), out.vision, out.motor, out.kl)
        return out

    monkeypatch.setattr(VPCNetwork, "forward", poisoned)
    with pytest.raises(NonFiniteLossError, match=r"epoch 2, batch 2.*last good checkpoint \(epoch 1\)"):
        vpc.train(dataset, run, tiny(), epochs=3, resume=True, progress=False)
    assert snapshot(run) == before  # nothing overwritten, no temporary files left
    assert read_checkpoint(run)["epoch"] == 1


def test_bad_input_gets_one_clear_error_and_writes_nothing(dataset, tmp_path, capsys):
    missing = write_synthetic_dataset(tmp_path / "m.h5", n_episodes=2, T=10, drop_attrs=("joint_ranges",))
    with pytest.raises(DatasetError, match="joint_ranges"):
        cli("--data", missing, "--preset", "tiny", "--epochs", 1, "--out", tmp_path / "r1")
    small = write_synthetic_dataset(tmp_path / "s.h5", n_episodes=2, T=10, image_size=32)
    with pytest.raises(DatasetError, match="image_size 32"):
        cli("--data", small, "--preset", "tiny", "--epochs", 1, "--out", tmp_path / "r2")
    assert not (tmp_path / "r1").exists() and not (tmp_path / "r2").exists()

    with pytest.raises(SystemExit) as e:
        cli("--data", dataset, "--preset", "huge", "--epochs", 1, "--out", tmp_path / "r3")
    assert e.value.code == 2 and "invalid choice: 'huge'" in capsys.readouterr().err
    with pytest.raises(ConfigError, match="unknown preset 'huge'"):
        vpc.VPCConfig.from_preset("huge")
    with pytest.raises(ConfigError, match="unknown config field 'lr_posteriors'"):
        cli("--data", dataset, "--preset", "tiny", "--epochs", 1, "--out", tmp_path / "r3", "--set", "lr_posteriors=1")
    assert not (tmp_path / "r3").exists()

    run = tmp_path / "run"
    cli("--data", dataset, "--preset", "tiny", "--epochs", 1, "--out", run, "--batch-size", 2)
    before = snapshot(run)
    with pytest.raises(RunDirError, match=r"another config \(background_memory: true vs false"):
        cli("--data", dataset, "--preset", "tiny", "--epochs", 2, "--out", run, "--batch-size", 2,
            "--resume", "--no-background-memory")
    with pytest.raises(RunDirError, match="visual_channels"):
        cli("--data", dataset, "--preset", "cpu", "--epochs", 2, "--out", run, "--batch-size", 2, "--resume")
    with pytest.raises(RunDirError, match="pass --resume"):
        cli("--data", dataset, "--preset", "tiny", "--epochs", 2, "--out", run, "--batch-size", 2)
    other = write_synthetic_dataset(tmp_path / "o.h5", n_episodes=4, T=10, seed=5)
    with pytest.raises(RunDirError, match="other data"):
        cli("--data", other, "--preset", "tiny", "--epochs", 2, "--out", run, "--batch-size", 2, "--resume")
    assert snapshot(run) == before
    with pytest.raises(RunDirError, match="nothing|no checkpoint.pt to resume"):
        cli("--data", dataset, "--preset", "tiny", "--epochs", 1, "--out", tmp_path / "empty", "--resume")
    if not torch.cuda.is_available():
        with pytest.raises(ConfigError, match="no CUDA device"):
            cli("--data", dataset, "--preset", "tiny", "--epochs", 1, "--out", tmp_path / "r4", "--device", "cuda")


def test_load_returns_the_trained_model_and_refuses_mismatches(dataset, tmp_path):
    result = vpc.train(dataset, tmp_path / "run", tiny(), epochs=1, progress=False)
    model, config = vpc.load(tmp_path / "run")
    run = vpc.load(tmp_path / "run" / "checkpoint.pt", data=dataset, config=result.config, same_episodes=True)
    assert config == result.config == run.config and run.epoch == 1 and not model.training
    for (k, a), b in zip(result.model.state_dict().items(), model.state_dict().values()):
        assert torch.equal(a, b), k
    s0 = torch.zeros(1, config.s0_dim)
    with torch.no_grad():
        result.model.eval()
        assert torch.equal(result.model.rollout(s0, 4).frame, model.rollout(s0, 4).frame)
    # a test split of the same format is fine (planning); the very same episodes are not
    test = write_synthetic_dataset(tmp_path / "test.h5", n_episodes=3, T=10, seed=9, split="test")
    vpc.load(tmp_path / "run", data=test)
    with pytest.raises(CheckpointError, match="split.*n_episodes"):
        vpc.load(tmp_path / "run", data=test, same_episodes=True)
    longer = write_synthetic_dataset(tmp_path / "long.h5", n_episodes=3, T=12)
    with pytest.raises(CheckpointError, match=r"does not fit this dataset \(T: 10 vs 12"):
        vpc.load(tmp_path / "run", data=longer)
    with pytest.raises(CheckpointError, match="s0_dim: 16 vs 4"):
        vpc.load(tmp_path / "run", config=result.config.replace(s0_dim=4))
    with pytest.raises(CheckpointError, match="no checkpoint"):
        vpc.load(tmp_path / "nowhere")
    (tmp_path / "bad.pt").write_bytes(b"garbage")
    with pytest.raises(CheckpointError, match="cannot be read"):
        vpc.load(tmp_path / "bad.pt")


def test_train_command_prints_one_error_line(dataset, tmp_path, capsys):
    from executor.app.cli import main

    missing = write_synthetic_dataset(tmp_path / "m.h5", n_episodes=2, T=10, drop_attrs=("T",))
    assert main(["train", "--data", str(missing), "--epochs", "1", "--out", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("vpc-stack train: error: dataset")
    assert "lacks root attribute(s) T" in err[0]
    assert not (tmp_path / "r").exists()


def test_a_branch_can_start_a_head_afresh_and_keeps_the_rest(dataset, tmp_path):
    """--reinit attention_head: the branch's attention head is a fresh initialisation (the
    window centred at its starting size), its AdamW moments are gone, every other weight and
    moment is the source's; branch.json says so. An unknown part, or --reinit without
    --branch-from, is one error that names the fix, and nothing is written."""
    src, br = tmp_path / "src", tmp_path / "br"
    cli("--data", dataset, "--preset", "tiny", "--epochs", 2, "--out", src, "--batch-size", 2)
    cli("--data", dataset, "--epochs", 2, "--out", br, "--branch-from", src, "--reinit", "attention_head")
    a, b = read_checkpoint(src), read_checkpoint(br)
    torch.manual_seed(0)  # train() seeds (default 0), then builds the network: its fresh initialisation
    fresh = VPCNetwork(vpc.VPCConfig.from_dict(b["config"])).attention_head.state_dict()
    for k in a["model"]:
        if k.startswith("attention_head."):
            assert torch.equal(b["model"][k], fresh[k[len("attention_head."):]]), k
            assert not torch.equal(a["model"][k], b["model"][k]), k  # the source's head had trained
        else:
            assert torch.equal(a["model"][k], b["model"][k]), k
    sa, sb = a["optimizer"]["state"], b["optimizer"]["state"]
    assert set(sb) < set(sa) and len(sa) - len(sb) == len(fresh)  # the head's moments, and only those, dropped
    for i in sb:
        assert torch.equal(sa[i]["exp_avg"], sb[i]["exp_avg"])
    assert json.loads((br / "branch.json").read_text())["config_changes"] == ["attention_head: re-initialised"]
    with pytest.raises(RunDirError, match="--reinit re-initialises part of a branch: give --branch-from"):
        cli("--data", dataset, "--preset", "tiny", "--epochs", 1, "--out", tmp_path / "b2", "--reinit", "motor_head")
    assert not (tmp_path / "b2").exists()
    with pytest.raises(RunDirError, match="not a part a branch can re-initialise; choose from attention_head"):
        vpc.train(dataset, tmp_path / "b3", tiny(), epochs=3, branch_from=src, reinit=["dorsal"], progress=False)
    assert not (tmp_path / "b3").exists()


def test_the_attention_head_restarts_after_its_epoch_and_a_resume_draws_it_alike(dataset, tmp_path):
    """attention_restart_epoch=1: after one epoch the attention head is a fresh initialisation
    drawn from the seed and the epoch, its AdamW moments are gone and nothing else changes; two
    epochs in one run equal one epoch resumed to two; the restart changes the trained head."""
    from vpc.training.loop import restart_attention_head

    cfg = tiny(attention_restart_epoch=1)
    one, two, plain = tmp_path / "one", tmp_path / "two", tmp_path / "plain"
    vpc.train(dataset, one, cfg, epochs=2, progress=False)
    with pytest.warns(UserWarning, match="does not restart in this run"):
        vpc.train(dataset, two, cfg, epochs=1, progress=False)
    vpc.train(dataset, two, cfg, epochs=2, resume=True, progress=False)
    vpc.train(dataset, plain, tiny(), epochs=2, progress=False)
    a, b, c = read_checkpoint(one), read_checkpoint(two), read_checkpoint(plain)
    for k in a["model"]:
        assert torch.equal(a["model"][k], b["model"][k]), k
    assert not torch.equal(a["model"]["attention_head.net.3.weight"], c["model"]["attention_head.net.3.weight"])

    model = vpc.load(one).model
    optimizer = torch.optim.AdamW(model.parameters(), lr=1e-3)
    sum((p**2).sum() for p in model.parameters()).backward()
    optimizer.step()  # moments for every parameter
    before = {k: v.clone() for k, v in model.state_dict().items()}
    state = torch.random.get_rng_state()
    restart_attention_head(model, optimizer, seed=0, epoch=1)
    assert torch.equal(torch.random.get_rng_state(), state)  # the global random state is untouched
    again = vpc.load(one).model
    restart_attention_head(again, torch.optim.AdamW(again.parameters()), seed=0, epoch=1)
    for k, v in model.state_dict().items():
        if k.startswith("attention_head."):
            assert torch.equal(v, again.state_dict()[k]), k  # drawn from the seed and the epoch
        else:
            assert torch.equal(v, before[k]), k
    assert torch.allclose(model.attention_head.net[-1].bias[1:], torch.zeros(2))  # centred
    head = set(model.attention_head.parameters())
    assert head and not any(p in optimizer.state for p in head)
    assert any(p in optimizer.state for p in model.parameters() if p not in head)


def test_a_branch_can_start_from_an_export_and_an_export_cannot_be_resumed(dataset, tmp_path):
    """A weights-only export (runs/shipped is one) can be branched: the branch starts from its
    weights with fresh optimiser moments, and branch.json says so. --resume of an export is one
    error that names the fix, and leaves the export as it was."""
    from vpc.training.export import export_run

    src, exp, br = tmp_path / "src", tmp_path / "exp", tmp_path / "br"
    vpc.train(dataset, src, tiny(), epochs=1, progress=False)
    export_run(src, exp, half=False)
    vpc.train(dataset, br, tiny(), epochs=1, branch_from=exp, reinit=["attention_head"], progress=False)
    a, b = read_checkpoint(exp), read_checkpoint(br)
    for k in a["model"]:
        if not k.startswith("attention_head."):
            assert torch.equal(a["model"][k], b["model"][k]), k
    assert b["optimizer"] is not None and b["epoch"] == 1
    assert json.loads((br / "branch.json").read_text())["config_changes"] == [
        "optimiser: started afresh (the source has weights only)", "attention_head: re-initialised"]
    before = snapshot(exp)
    with pytest.raises(RunDirError, match="weights only .* cannot be resumed; branch from it instead"):
        vpc.train(dataset, exp, tiny(), epochs=2, resume=True, progress=False)
    assert snapshot(exp) == before


def test_an_attention_restart_at_or_past_the_last_epoch_is_said(dataset, tmp_path):
    """attention_restart_epoch >= --epochs: the head would not restart in this call, and the run
    says so (one warning naming the field and the fix); below it, nothing is said."""
    with pytest.warns(UserWarning, match=r"attention_restart_epoch=3 is not below --epochs 2.*more than 3 epochs"):
        vpc.train(dataset, tmp_path / "late", tiny(attention_restart_epoch=3), epochs=2, progress=False)
    with warnings.catch_warnings():
        warnings.simplefilter("error", UserWarning)
        vpc.train(dataset, tmp_path / "due", tiny(attention_restart_epoch=1), epochs=2, progress=False)


def test_a_branch_can_go_on_with_more_scenes_under_the_sources_motor_encoding(dataset, tmp_path):
    """--branch-from onto other episodes of the same format (more scenes): an amortised source's
    branch starts from its weights, keeps its motor encoding (not the new data's refit), trains
    on the new episodes, says so in branch.json and resumes. A free-posterior source, data of
    another format, or joints beyond the encoded span: each one error, nothing written."""
    import h5py
    import numpy as np

    from vpc.data import read_dataset
    from vpc.model.motor import encoding_from_data

    src, br = tmp_path / "src", tmp_path / "br"
    amortised = tiny(intention="amortised")
    vpc.train(dataset, src, amortised, epochs=1, progress=False)
    span = np.asarray(read_checkpoint(src)["config"]["motor_range"], dtype=np.float32)
    more = write_synthetic_dataset(tmp_path / "more.h5", n_episodes=6, T=10, seed=5)
    with h5py.File(more, "r+") as f:  # other scenes whose joints stay inside the source's range
        for g in f["episodes"].values():
            g["joints"][...] = np.clip(g["joints"][...], span[:, 0], span[:, 1])
    refit = encoding_from_data(read_dataset(more).joints, amortised.n_refs, amortised.motor_margin)
    a = read_checkpoint(src)
    assert [list(r) for r in refit[0]] != a["config"]["motor_range"]  # the new data alone would refit it
    vpc.train(more, br, amortised, epochs=2, branch_from=src, progress=False)
    b = read_checkpoint(br)
    assert b["epoch"] == 2 and b["config"]["n_sequences"] == 6
    for k in ("motor_range", "motor_sigma"):
        assert b["config"][k] == a["config"][k], k
    assert b["fingerprint"]["fields"]["n_episodes"] == 6
    info = json.loads((br / "branch.json").read_text())
    assert "n_episodes: 4 vs 6" in info["data_changes"] and "n_sequences: 4 vs 6" in info["config_changes"]
    assert not torch.equal(a["model"]["motor_head.net.3.weight"], b["model"]["motor_head.net.3.weight"])
    vpc.train(more, br, amortised, epochs=3, resume=True, progress=False)
    c = read_checkpoint(br)
    assert c["epoch"] == 3 and c["config"]["motor_range"] == a["config"]["motor_range"]

    free = tmp_path / "free"
    vpc.train(dataset, free, tiny(), epochs=1, progress=False)
    with pytest.raises(RunDirError, match="free posteriors are one parameter row per training episode"):
        vpc.train(more, tmp_path / "b1", tiny(), epochs=2, branch_from=free, progress=False)
    longer = write_synthetic_dataset(tmp_path / "longer.h5", n_episodes=4, T=12, seed=5)
    with pytest.raises(RunDirError, match=r"data of another format \(T: 10 vs 12"):
        vpc.train(longer, tmp_path / "b2", amortised, epochs=2, branch_from=src, progress=False)
    wide = write_synthetic_dataset(tmp_path / "wide.h5", n_episodes=4, T=10, seed=6)
    lo, hi = a["config"]["motor_range"][0]
    far = hi + 0.5 * (hi - lo)  # beyond the 0.2-margin span, inside the Panda's range
    with h5py.File(wide, "r+") as f:
        assert far < f.attrs["joint_ranges"][0][1]
        f["episodes/0/joints"][3, 0] = far
    with pytest.raises(RunDirError, match=r"joints leave the span of the run's motor encoding \(panda_joint1"):
        vpc.train(wide, tmp_path / "b3", amortised, epochs=2, branch_from=src, progress=False)
    assert not any((tmp_path / d).exists() for d in ("b1", "b2", "b3"))
