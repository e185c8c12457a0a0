"""The command line: outputs checked before any work, held-out warnings, one set of flag names
(issue 13, items 8 and 11, and the flag/help consistency); bad flag values and data (issue 28, items 6, 7,
12, 16 and 19)."""

import argparse
import re

import pytest

import vpc
from executor.app.cli import build_parser, main
from vpc.synthetic import write_synthetic_dataset

pytestmark = pytest.mark.usefixtures("one_torch_thread")
QUICK = ["--plan-epochs", "1", "--samples", "1", "--restarts", "1", "--threads", "1", "--no-progress"]


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A tiny model trained one epoch on 4 synthetic episodes: (run directory, its training data)."""
    d = tmp_path_factory.mktemp("cli")
    data = write_synthetic_dataset(d / "train.h5", n_episodes=4, T=10)
    vpc.train(data, d / "run", vpc.VPCConfig.from_preset("tiny", batch_size=2), epochs=1, progress=False)
    return d / "run", data


def error_line(capsys):
    lines = [ln for ln in capsys.readouterr().err.strip().splitlines() if ln.strip()]
    assert len(lines) == 1, lines
    return lines[0]


@pytest.mark.parametrize("command", ["run", "demo"])
def test_run_refuses_a_file_as_out_before_planning(tmp_path, monkeypatch, capsys, command):
    import executor.execution.pipeline

    monkeypatch.setattr(executor.execution.pipeline, "plan_then_execute",
                        lambda *a, **kw: pytest.fail("planned before checking --out"))
    f = tmp_path / "f"
    f.write_text("x\n")
    argv = [command, "--out", str(f)] + (["--goal", "GBR"] if command == "run" else [])
    assert main(argv) == 2
    line = error_line(capsys)
    assert line.startswith(f"vpc-stack {command}: error: --out {f} exists and is not a directory")
    assert f.read_text() == "x\n"


def test_plan_and_eval_check_their_outputs_before_planning(trained, tmp_path, monkeypatch, capsys):
    import vpc.evaluation.evaluate
    import vpc.model.checkpoint

    run, data = trained
    f = tmp_path / "f"
    f.write_text("x\n")
    with monkeypatch.context() as m:
        m.setattr(vpc.model.checkpoint, "load",
                  lambda *a, **kw: pytest.fail("loaded before checking --out"))
        m.setattr(vpc.evaluation.evaluate, "evaluate_run",
                  lambda *a, **kw: pytest.fail("planned before checking --json"))
        for argv, msg in [
            (["plan", "--run", run, "--data", data, "--episode", 0, "--out", f / "p.npz"], "is not a directory"),
            (["plan", "--run", run, "--data", data, "--episode", 0, "--out", tmp_path / "p.npz",
              "--figures", f], "exists and is not a directory"),
            (["eval", "--run", run, "--data", data, "--json", f / "e.json"], "is not a directory"),
            (["eval", "--run", run, "--data", data, "--json", tmp_path], "is a directory"),
        ]:
            assert main([str(x) for x in argv] + QUICK) == 2, argv
            assert msg in error_line(capsys), argv
    out = tmp_path / "p.npz"
    out.write_bytes(b"old")
    assert main(["plan", "--run", str(run), "--data", str(data), "--episode", "0", "--out", str(out)] + QUICK) == 0
    assert f"--out {out} exists and will be replaced" in capsys.readouterr().err
    assert out.read_bytes() != b"old"


def test_eval_on_the_run_s_own_training_data_warns(trained, tmp_path, capsys):
    """Item 11 (eval): the fingerprint says which data the run was trained on."""
    run, data = trained
    assert main(["eval", "--run", str(run), "--data", str(data), "--episodes", "1",
                 "--json", str(tmp_path / "e.json")] + QUICK) == 0
    err = capsys.readouterr().err
    assert "warning:" in err and "own training data" in err
    test = write_synthetic_dataset(tmp_path / "test.h5", n_episodes=2, T=10, seed=3, split="test")
    assert main(["eval", "--run", str(run), "--data", str(test), "--episodes", "1",
                 "--json", str(tmp_path / "e2.json")] + QUICK) == 0
    assert "warning" not in capsys.readouterr().err


def subcommands():
    p = build_parser()
    return p, p._subparsers._group_actions[0].choices


def test_help_shows_one_set_of_flag_names_and_no_backticks():
    p, subs = subcommands()
    assert "`" not in p.format_help()
    flags = {}
    for name, s in subs.items():
        text = s.format_help()
        assert s.description, f"{name} has no description"
        assert "`" not in text, name
        flags[name] = set(re.findall(r"(--[a-z][a-z0-9-]*)", text))
        for a in s._actions:  # every shown option has a help text
            if a.option_strings and a.help is not argparse.SUPPRESS:
                assert a.help, (name, a.option_strings)
    shown = set().union(*flags.values())
    assert "--quiet" not in shown and "--no-progress" in flags["collect"] & flags["run"] & flags["demo"]
    for name in ("plan", "eval", "run", "demo", "probe"):
        assert "--plan-epochs" in flags[name] and "--epochs" not in flags[name], name
    assert "--epochs" in flags["train"]  # the training epochs


def test_old_flag_spellings_still_parse():
    p, _ = subcommands()
    a = p.parse_args(["plan", "--run", "r", "--data", "d", "--episode", "0", "--out", "o.npz", "--epochs", "3"])
    assert a.plan_epochs == 3
    a = p.parse_args(["eval", "--run", "r", "--data", "d", "--json", "o.json", "--epochs", "2", "--no-progress"])
    assert a.plan_epochs == 2 and a.no_progress
    a = p.parse_args(["collect", "--split", "train", "--episodes", "1", "--out", "o.h5", "--quiet"])
    assert a.no_progress
    a = p.parse_args(["run", "--goal", "GBR", "--out", "o", "--quiet", "--plan-epochs", "4"])
    assert a.no_progress and a.plan_epochs == 4


# ------------------------------------------------------------------ issue 28: bad flag values

def test_threads_below_one_are_refused_and_beyond_the_cores_capped_with_a_warning(trained, tmp_path, capsys,
                                                                                  monkeypatch):
    """Issue 28, item 6: --threads 1000 made a plan hundreds of times slower without a word."""
    import torch

    import vpc.hardware

    run, data = trained
    monkeypatch.setattr(vpc.hardware, "usable_cores", lambda: 2, raising=False)
    used = []
    monkeypatch.setattr(torch, "set_num_threads", used.append)
    i = QUICK.index("--threads")
    quick = QUICK[:i] + QUICK[i + 2:]
    plan = ["plan", "--run", str(run), "--data", str(data), "--episode", "0", "--out", str(tmp_path / "p.npz")]
    assert main(plan + quick + ["--threads", "1000"]) == 0
    err = capsys.readouterr().err
    assert "vpc-stack plan: warning: --threads 1000 is more than the 2 CPU core(s)" in err and "using 2" in err
    assert used == [2]
    for n in ("0", "-3"):
        assert main(plan + quick + ["--threads", n]) == 2
        assert error_line(capsys) == f"vpc-stack plan: error: --threads must be an integer >= 1, not {n}"
    assert main(["train", "--data", str(data), "--preset", "tiny", "--epochs", "1", "--out", str(tmp_path / "run"),
                 "--set", "batch_size=2", "--no-progress", "--threads", "1000"]) == 0
    assert "vpc-stack train: warning: --threads 1000 is more than the 2 CPU core(s)" in capsys.readouterr().err
    assert used[-1] == 2


@pytest.mark.parametrize("item", ["visual_channels=abc", "view_size=0", "n_refs=0", "visual_channels=[0,0,0]",
                                  "visual_channels=5"])
def test_bad_set_values_are_one_error_line_and_write_nothing(trained, tmp_path, capsys, item):
    """Item 7: they crashed with a ValueError, ZeroDivisionError, IndexError or RuntimeError (the
    last after writing config.json)."""
    out = tmp_path / "run"
    assert main(["train", "--data", str(trained[1]), "--preset", "tiny", "--epochs", "1", "--out", str(out),
                 "--threads", "1", "--no-progress", "--set", item]) == 2
    line = error_line(capsys)
    assert line.startswith(f"vpc-stack train: error: --set {item}: ") and item.split("=")[0] in line, line
    assert not out.exists()


def test_train_names_the_probe_episodes_flag_and_a_directory_given_as_data(trained, tmp_path, capsys):
    """Item 19 (train): --probe-episodes 0 was reported as '--episodes must be >= 1', and
    --data DIR as a directory that 'does not exist'."""
    data = str(trained[1])
    train = ["train", "--preset", "tiny", "--epochs", "1", "--out", str(tmp_path / "run"), "--no-progress"]
    assert main(train + ["--data", data, "--probe-every", "1", "--probe-data", data, "--probe-episodes", "0"]) == 2
    assert error_line(capsys) == "vpc-stack train: error: --probe-episodes must be >= 1, not 0 (the training " \
                                 "and validation episodes each probe plans)"
    assert main(train + ["--data", str(tmp_path)]) == 2
    line = error_line(capsys)
    assert f"dataset {tmp_path} is a directory; a dataset is one .h5 file" in line and "does not exist" not in line
    assert not (tmp_path / "run").exists()


def test_plan_refuses_another_layout_version_and_joints_outside_the_ranges(trained, tmp_path, capsys):
    """Items 12 and 16 (plan): such files were planned from silently (DTW 7070 for 1000 rad)."""
    import shutil

    import h5py

    run, data = trained
    for name, edit, msg in [
        ("v99.h5", lambda f: f.attrs.__setitem__("version", 99), "has layout version 99"),
        ("far.h5", lambda f: f["episodes/0/joints"].__setitem__((2, 0), 1000.0), "outside the file's joint_ranges"),
    ]:
        bad = tmp_path / name
        shutil.copy(data, bad)
        with h5py.File(bad, "r+") as f:
            edit(f)
        assert main(["plan", "--run", str(run), "--data", str(bad), "--episode", "0",
                     "--out", str(tmp_path / "p.npz")] + QUICK) == 2
        line = error_line(capsys)
        assert line.startswith(f"vpc-stack plan: error: dataset {bad}") and msg in line, line
    assert not (tmp_path / "p.npz").exists()
