"""Reliability, round 2 (issue 28): kills while saving, stale temporary files, outputs checked
before any work, long names, full disks, bad seeds, bad result files, scene and API misuse."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from executor.app.cli import main

ROOT = Path(__file__).resolve().parents[1]


def error_line(capsys):
    lines = [ln for ln in capsys.readouterr().err.strip().splitlines() if ln.strip()]
    assert len(lines) == 1, lines
    return lines[0]


def dead_pid():
    return int(subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True,
                              text=True).stdout)


def listing(d):
    return sorted((str(p.relative_to(d)), p.read_text() if p.is_file() else None) for p in d.rglob("*"))


class FakeResult:
    """What ``_run_and_save`` needs of a :class:`executor.execution.pipeline.Result` (its figures and
    replay page stand in for those the CLI draws of it); every file it writes
    holds ``tag``, so that a mixed set shows. ``kill_at`` raises KeyboardInterrupt (a kill) when
    that file is about to be written."""

    def __init__(self, tag, kill_at=None):
        from types import SimpleNamespace

        self.tag, self.kill_at = tag, kill_at
        self.goal, self.report, self.goal_identification = tag, None, None
        self.outcome = SimpleNamespace(success=True, reason="ok")

    def _write(self, what, path):
        if what == self.kill_at:
            raise KeyboardInterrupt
        path.write_text(self.tag)

    def save_figures(self, d):
        d.mkdir(parents=True, exist_ok=True)
        self._write("figures", d / "plan.png")
        (d / f"{self.tag}.png").write_text(self.tag)

    def save_html(self, path):
        self._write("html", path)

    def save_json(self, path):
        if self.kill_at == "json":
            raise KeyboardInterrupt
        path.write_text(json.dumps({"goal": self.tag, "scene": {"blocks": [[0.5, 0, 0.025]] * 3}}))

    def to_json(self):
        return {"timings_s": {}}


def fake_run(monkeypatch, out, result):
    import executor.app.cli
    import executor.app.viewer
    import executor.execution.pipeline

    monkeypatch.setattr(executor.execution.pipeline, "plan_then_execute", lambda *a, **kw: result)
    monkeypatch.setattr(executor.app.cli, "save_result_figures", lambda res, d: res.save_figures(d))
    monkeypatch.setattr(executor.app.viewer, "save_replay", lambda res, path: res.save_html(path))
    return main(["run", "--goal", "GBR", "--out", str(out), "--threads", "1", "--no-progress"])


def tags(out):
    """The tags of the files of a run's output set (one tag: a consistent set)."""
    found = {p.read_text() if p.suffix != ".json" else json.loads(p.read_text())["goal"]
             for p in out.rglob("*") if p.is_file() and p.name != "note.txt"}
    found |= {p.stem for p in (out / "figures").glob("*.png") if p.stem != "plan"}
    return found


@pytest.mark.parametrize("kill_at", ["figures", "html", "json", "commit"])
def test_a_killed_run_never_leaves_a_mixed_result(tmp_path, monkeypatch, capsys, kill_at):
    """Item 2: the kill lands while the new set is written (figures, page, result.json) or
    while it is renamed into place: OUT holds the old set, or no result.json (which view
    refuses); never new figures or a new page beside the old result.json."""
    out = tmp_path / "OUT"
    assert fake_run(monkeypatch, out, FakeResult("old")) == 0
    (out / "note.txt").write_text("mine")  # a user's file stays
    before = listing(out)
    if kill_at == "commit":
        real = os.replace
        monkeypatch.setattr(os, "replace", lambda a, b: (_ for _ in ()).throw(KeyboardInterrupt)
                            if Path(b).name == "replay.html" else real(a, b))
        assert fake_run(monkeypatch, out, FakeResult("new")) == 130
        monkeypatch.setattr(os, "replace", real)
        assert not (out / "result.json").exists()  # new figures, no result: incomplete, not mixed
        capsys.readouterr()
        assert main(["view", str(out)]) == 2
        assert "no result.json" in error_line(capsys)
    else:
        assert fake_run(monkeypatch, out, FakeResult("new", kill_at=kill_at)) == 130
        assert listing(out) == before  # the old set, whole
    assert sorted(p.name for p in tmp_path.iterdir()) == ["OUT"]  # no temporary directory left
    assert fake_run(monkeypatch, out, FakeResult("new")) == 0
    assert tags(out) == {"new"} and (out / "note.txt").read_text() == "mine"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["OUT"]


def test_a_run_killed_by_sigkill_leaves_a_temporary_directory_that_the_next_run_removes(tmp_path, monkeypatch):
    """Item 2: kill -9 skips every clean-up; the dead process's directory goes with the next run."""
    out = tmp_path / "OUT"
    stale = tmp_path / f"OUT.{dead_pid()}.tmp"
    (stale / "figures").mkdir(parents=True)
    (stale / "replay.html").write_text("half")
    assert fake_run(monkeypatch, out, FakeResult("new")) == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["OUT"] and tags(out) == {"new"}


# --------------------------------------------------------------------------- item 15

QUICK = ["--plan-epochs", "1", "--samples", "1", "--restarts", "1", "--threads", "1", "--no-progress"]


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A tiny model trained one epoch on 4 synthetic episodes: (run directory, its training data)."""
    import torch

    import vpc
    from vpc.synthetic import write_synthetic_dataset

    d = tmp_path_factory.mktemp("round2")
    data = write_synthetic_dataset(d / "train.h5", n_episodes=4, T=10)
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        vpc.train(data, d / "run", vpc.VPCConfig.from_preset("tiny", batch_size=2), epochs=1, progress=False)
    finally:
        torch.set_num_threads(n)
    return d / "run", data


KILL_BEFORE_RENAME = """
import os, signal, sys
import vpc.files
real = vpc.files._fsync_path
def fsync_then_die(path, directory=False):
    real(path, directory)
    if str(path).endswith(".tmp") and not directory:
        os.kill(os.getpid(), signal.SIGKILL)  # the temporary file is whole, the rename not done
vpc.files._fsync_path = fsync_then_die
from executor.app.cli import main
main(sys.argv[1:])
"""


def killed_at_the_rename(argv):
    r = subprocess.run([sys.executable, "-c", KILL_BEFORE_RENAME, *map(str, argv)], cwd=ROOT,
                       env=dict(os.environ, MUJOCO_GL="egl", OMP_NUM_THREADS="1"), capture_output=True,
                       text=True, timeout=300)
    assert r.returncode == -9, r.stderr


@pytest.mark.parametrize("command", ["plan", "eval"])
def test_temporary_files_of_killed_commands_go_with_the_next_write(trained, tmp_path, command, capsys):
    """Item 15: kill -9 between writing PLAN.npz.<pid>.tmp (or E.json.<pid>.tmp) and its rename;
    the next successful write of the same output removes it (a live process's stays)."""
    run, data = trained
    out = tmp_path / ("p.npz" if command == "plan" else "e.json")
    argv = (["plan", "--run", run, "--data", data, "--episode", 0, "--out", out] if command == "plan" else
            ["eval", "--run", run, "--data", data, "--episodes", 1, "--json", out]) + QUICK
    killed_at_the_rename(argv)
    stale = [p.name for p in tmp_path.iterdir()]
    assert len(stale) == 1 and stale[0].startswith(out.name + ".") and stale[0].endswith(".tmp"), stale
    mine = tmp_path / f"{out.name}.1.tmp"  # pid 1 is alive: not stale
    mine.write_text("")
    assert main([str(x) for x in argv]) == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([out.name, mine.name]), list(tmp_path.iterdir())


def test_a_stale_temporary_file_of_a_dead_pid_goes_with_the_next_atomic_write(tmp_path):
    """Item 15 (the helper every output goes through): only ``<name>.<dead pid>.tmp`` goes."""
    from vpc.files import atomic_write_text

    pid = dead_pid()
    stale = tmp_path / f"e.json.{pid}.tmp"
    stale.write_text("half")
    other = tmp_path / f"other.json.{pid}.tmp"  # another output's: left to that output's writes
    other.write_text("half")
    atomic_write_text(tmp_path / "e.json", "{}\n")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["e.json", other.name]


# --------------------------------------------------------------------------- item 11


@pytest.mark.parametrize("content, says", [
    ("{not json", "is not a readable result"),
    (json.dumps({"scene": {"split": "test"}}), "has no scene.blocks"),
    (json.dumps({"scene": {"blocks": [[0, 0]]}}), "has no scene.blocks"),
    (json.dumps([1, 2]), "has no scene.blocks"),
    (b"\xff\xfe", "is not a readable result"),
])
def test_view_serve_of_a_bad_result_json_is_one_line(tmp_path, monkeypatch, capsys, content, says):
    """Item 11: a JSONDecodeError or KeyError traceback before; one line, and no server started."""
    import executor.app.viewer

    monkeypatch.setattr(executor.app.viewer, "Viewer", lambda *a, **kw: pytest.fail("started a server"))
    (tmp_path / "replay.html").write_text("<html></html>")
    f = tmp_path / "result.json"
    f.write_bytes(content if isinstance(content, bytes) else content.encode())
    assert main(["view", str(tmp_path), "--serve"]) == 2
    line = error_line(capsys)
    assert line.startswith("vpc-stack view: error: ") and str(f) in line and says in line, line


# --------------------------------------------------------------------------- item 19


def test_every_subcommand_that_works_for_a_while_takes_no_progress():
    """Item 19: the README promises --no-progress everywhere; probe refused it."""
    from executor.app.cli import build_parser

    p = build_parser()
    subs = p._subparsers._group_actions[0].choices
    for name, s in subs.items():
        if name != "view":  # view does no work to report
            assert "--no-progress" in s.format_help(), name
    a = p.parse_args(["probe", "--run", "r", "--train", "t.h5", "--no-progress"])
    assert a.no_progress


# --------------------------------------------------------------------------- item 3


def no_work(monkeypatch):
    """Make every subcommand's first real work fail the test."""
    import executor.sim.collect
    import executor.execution.pipeline
    import vpc
    import vpc.model.checkpoint
    import vpc.training.loop

    def fail(what):
        return lambda *a, **kw: pytest.fail(f"{what} before checking the output")

    monkeypatch.setattr(executor.sim.collect, "_collect_one", fail("collected"))
    monkeypatch.setattr(vpc.training.loop, "train", fail("trained"))
    monkeypatch.setattr(vpc.model.checkpoint, "load", fail("loaded the run"))
    monkeypatch.setattr(vpc.model.checkpoint, "read_checkpoint", fail("read the run"))
    monkeypatch.setattr(executor.execution.pipeline, "plan_then_execute", fail("planned"))
    monkeypatch.setattr(vpc, "load", fail("loaded the run"))


def every_output(run, data, where, name=None):
    """(argv, flag) of every subcommand's outputs, each under ``where`` (named ``name``)."""
    def at(default):
        suffix = Path(default).suffix
        return str(where / (name[:len(name) - len(suffix)] + suffix if name else default))

    return [
        (["collect", "--split", "train", "--episodes", 1, "--workers", 1, "--out", at("c.h5")], "--out"),
        (["train", "--data", data, "--preset", "tiny", "--epochs", 1, "--out", at("run")], "--out"),
        (["plan", "--run", run, "--data", data, "--episode", 0, "--out", at("p.npz")], "--out"),
        (["plan", "--run", run, "--data", data, "--episode", 0, "--out", where.parent / "ok.npz",
          "--figures", at("figs")], "--figures"),
        (["eval", "--run", run, "--data", data, "--json", at("e.json")], "--json"),
        (["run", "--goal", "GBR", "--out", at("out")], "--out"),
        (["demo", "--out", at("out")], "--out"),
        (["probe", "--run", run, "--train", data, "--json", at("p.json")], "--json"),
    ]


OUTPUTS = ["collect", "train", "plan", "plan --figures", "eval", "run", "demo", "probe"]


@pytest.mark.parametrize("case", range(len(OUTPUTS)), ids=OUTPUTS)
def test_every_output_is_tried_before_any_work(trained, monkeypatch, capsys, tmp_path, case):
    """Item 3: as root, os.access says /proc is writable; the check creates and removes a file
    there instead (as a user, a chmod 500 parent fails the same way)."""
    run, data = trained
    no_work(monkeypatch)
    argv, flag = every_output(run, data, Path("/proc"))[case]
    argv = [str(tmp_path / "ok.npz") if str(x).endswith("ok.npz") else str(x) for x in argv]
    assert main(argv + ["--no-progress"]) == 2, argv
    line = error_line(capsys)
    assert line.startswith(f"vpc-stack {argv[0]}: error:") and f"{flag} /proc/" in line, line
    assert "not writable" in line and "choose another" in line, line
    assert list(tmp_path.iterdir()) == []


# --------------------------------------------------------------------------- item 9

LONG = "n" * 300


@pytest.mark.parametrize("case", range(len(OUTPUTS)), ids=OUTPUTS)
def test_a_name_over_the_limit_is_one_line_before_any_work(trained, monkeypatch, capsys, tmp_path, case):
    """Item 9: an [Errno 36] traceback before."""
    run, data = trained
    no_work(monkeypatch)
    argv, flag = every_output(run, data, tmp_path, name=LONG)[case]
    argv = [str(tmp_path / "ok.npz") if str(x).endswith("ok.npz") else str(x) for x in argv]
    assert main(argv + ["--no-progress"]) == 2, argv
    line = error_line(capsys)
    assert line.startswith(f"vpc-stack {argv[0]}: error: {flag} ") and "300 bytes" in line, line
    assert "shorter name" in line and list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("argv", [
    ["view", str(Path("/tmp") / LONG)],
    ["plan", "--run", str(Path("/tmp") / LONG), "--data", "d.h5", "--episode", "0", "--out", "p.npz"],
    ["eval", "--run", "RUN", "--data", str(Path("/tmp") / LONG), "--json", "e.json"],
], ids=["view", "plan --run", "eval --data"])
def test_an_input_name_over_the_limit_is_one_line(trained, argv, capsys, tmp_path, monkeypatch):
    """Item 9 (inputs): the OS's [Errno 36] becomes one line naming the limit."""
    monkeypatch.chdir(tmp_path)
    assert main([str(trained[0]) if x == "RUN" else x for x in argv]) == 2
    line = error_line(capsys)
    assert "too long" in line and "shorter name" in line, line


def test_a_name_near_the_limit_gets_temporary_names_that_fit(trained, monkeypatch, tmp_path, capsys):
    """Item 9: a valid 254-byte --out passed the check and then failed at the end, because
    <name>.<pid>.tmp is over 255 bytes."""
    from vpc.files import atomic_write_text

    run, data = trained
    name = "p" * 250 + ".npz"
    assert main(["plan", "--run", str(run), "--data", str(data), "--episode", "0",
                 "--out", str(tmp_path / name)] + QUICK) == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == [name]
    out = tmp_path / ("o" * 254)
    assert fake_run(monkeypatch, out, FakeResult("new")) == 0 and tags(out) == {"new"}
    assert atomic_write_text(tmp_path / ("j" * 255), "{}").read_text() == "{}"
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([name, out.name, "j" * 255])


def test_collect_refuses_a_name_whose_parts_directory_would_be_over_the_limit(tmp_path, monkeypatch):
    """Item 9 (collect): OUT.parts must fit too."""
    import executor.sim.collect as C
    from executor.sim.collect import CollectError, collect

    monkeypatch.setattr(C, "_collect_one", lambda job: pytest.fail("collected before checking --out"))
    with pytest.raises(CollectError, match="at most 249 bytes"):
        collect("train", 1, 0, tmp_path / ("c" * 252), T=20, workers=1, progress=False)
    assert list(tmp_path.iterdir()) == []


# --------------------------------------------------------------------------- item 10


def test_a_negative_seed_is_refused_before_any_work_and_leaves_nothing(tmp_path, monkeypatch, capsys):
    """Item 10: collect raised numpy's ValueError and left OUT.parts/manifest.json, which
    refused the next plain collect; run raised it too."""
    import executor.sim.collect as C

    no_work(monkeypatch)
    out = tmp_path / "c.h5"
    assert main(["collect", "--split", "train", "--episodes", "1", "--seed", "-1", "--out", str(out),
                 "--workers", "1", "--no-progress"]) == 2
    line = error_line(capsys)
    assert "--seed must be an integer >= 0" in line and "-1" in line, line
    assert list(tmp_path.iterdir()) == []
    assert main(["run", "--goal", "GBR", "--seed", "-1", "--out", str(tmp_path / "o"), "--no-progress"]) == 2
    assert "--seed must be an integer >= 0" in error_line(capsys)
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(C.CollectError, match="--seed"):
        C.collect("train", 1, 1.5, out, T=20, workers=1, progress=False)


# --------------------------------------------------------------------------- item 8


def with_file_size_limit(limit, *argv):
    """``vpc-stack ARGV`` under ``ulimit -f`` (bytes): writes past it fail with EFBIG (Python
    ignores SIGXFSZ), as on a full disk."""
    import resource

    def limited():
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    return subprocess.run([sys.executable, "-m", "executor.app.cli", *map(str, argv), "--no-progress"], cwd=ROOT,
                          env=dict(os.environ, MUJOCO_GL="egl", OMP_NUM_THREADS="1"), preexec_fn=limited,
                          capture_output=True, text=True, timeout=300)


def one_line(stderr):
    lines = [ln for ln in stderr.strip().splitlines() if ln.strip()]
    assert len(lines) == 1, stderr
    return lines[0]


@pytest.mark.parametrize("command", ["plan", "train", "collect"])
def test_a_full_disk_is_one_line_saying_what_was_kept(trained, tmp_path, command):
    """Item 8: torch's `enforce fail at inline_container.cc`, [Errno 27] tracebacks before, and
    collect left OUT.parts behind."""
    run, data = trained
    argv, limit, out = {
        "plan": (["plan", "--run", run, "--data", data, "--episode", 0, "--out", tmp_path / "p.npz", *QUICK[:-1]],
                 50_000, tmp_path / "p.npz"),
        "train": (["train", "--data", data, "--preset", "tiny", "--epochs", 1, "--batch-size", 2,
                   "--threads", 1, "--out", tmp_path / "run"], 1_000_000, tmp_path / "run" / "checkpoint.pt"),
        "collect": (["collect", "--split", "train", "--episodes", 1, "--T", 20, "--workers", 1,
                     "--out", tmp_path / "c.h5"], 100_000, tmp_path / "c.h5"),
    }[command]
    r = with_file_size_limit(limit, *argv)
    assert r.returncode == 2, r.stderr
    line = one_line(r.stderr)
    assert line.startswith(f"vpc-stack {command}: error: cannot write {out}: the disk is full"), line
    assert ("no episode had finished" if command == "collect" else "nothing was half-written") in line, line
    assert not out.exists() and not list(tmp_path.rglob("*.tmp")) and not list(tmp_path.glob("*.parts"))


def test_a_collect_out_of_space_keeps_its_finished_episodes_for_resume(tmp_path, monkeypatch):
    """Item 8 (collect): the space runs out while the file is assembled; the episode already
    collected is kept in OUT.parts and --resume finishes the file without collecting it again."""
    import errno

    import executor.sim.collect as C
    from vpc.data import read_dataset

    out = tmp_path / "c.h5"
    real = C._assemble

    def full(*a, **kw):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(C, "_assemble", full)
    with pytest.raises(C.CollectError, match=r"kept: the 1 finished episode\(s\) in .*c.h5.parts.*--resume"):
        C.collect("train", 1, 0, out, T=20, workers=1, progress=False)
    monkeypatch.setattr(C, "_assemble", real)
    monkeypatch.setattr(C, "_collect_one", lambda job: pytest.fail("collected the kept episode again"))
    stats = C.collect("train", 1, 0, out, T=20, workers=1, progress=False, resume=True)
    assert stats["collected_now"] == 0 and len(read_dataset(out, images=False)) == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c.h5"]


# --------------------------------------------------------------------------- item 17


def test_scene_refuses_overlapping_cubes_float_cells_and_malformed_cells():
    """Item 17: overlapping cubes were accepted (MuJoCo then pushes them apart, off
    Scene.blocks), 7.99 became 7, and malformed cells gave numpy's errors."""
    import numpy as np

    from robots.errors import SceneError
    from robots.scene import BLOCK_SIZE, Scene

    for cells, split in [([[3, 3], [3, 4], [6, 0]], "test"), ([[0, 0], [1, 1], [9, 9]], "train"),
                         ([[5, 5], [4, 6], [0, 0]], "test")]:
        with pytest.raises(SceneError, match=r"cm apart, so the 5 cm cubes would overlap; choose cells"):
            Scene(cells=cells, split=split)
    s = Scene(cells=[[0, 0], [2, 0], [9, 9]], split="train")  # 6.7 cm apart: room enough
    assert np.abs(s.blocks[0] - s.blocks[1]).max() >= BLOCK_SIZE
    with pytest.raises(SceneError, match="whole numbers.*7.99"):
        Scene(cells=[[7.99, 0], [0, 5], [4, 7]], split="test")
    assert Scene(cells=np.array([[7.0, 0], [0, 5], [4, 7]]), split="test").cells.dtype.kind == "i"
    for bad in ([[0, 0], [4, 5]], [[0, 0], [4, 5], [9]], "abc", [[0, 0], [4, 5], [9, "x"]], None,
                [[0, 0, 0], [4, 5, 0]], [[True, False], [False, True], [True, True]]):
        with pytest.raises(SceneError, match=r"cells must be 3 \(row, column\) pairs"):
            Scene(cells=bad, split="train")
    with pytest.raises(SceneError, match="seed must be an integer >= 0"):
        Scene.sample("test", seed=-1)


# --------------------------------------------------------------------------- item 18


def test_api_misuse_is_one_clear_error(trained, monkeypatch):
    """Item 18: model=123 was a TypeError, scene="GBR", plan={} and protocol={} AttributeErrors,
    and Protocol(epochs=2.5) planned 2 epochs."""
    import numpy as np

    import executor.execution.pipeline as P
    import vpc
    from executor.errors import PipelineError
    from robots.scene import Scene
    from vpc.errors import PlanningError

    monkeypatch.setattr(P, "Env", lambda *a, **kw: pytest.fail("started the simulator"))
    run, _ = trained
    scene = Scene.sample("test", seed=3)
    for kw, says in [({"scene": "GBR"}, "scene must be a robots.scene.Scene"),
                     ({"model": 123}, "model must be None"),
                     ({"model": (1, 2)}, "model must be None"),
                     ({"plan": {}}, "plan must be a vpc.Plan"),
                     ({"protocol": {}}, "protocol must be a vpc.Protocol"),
                     ({"protocol": {"epochs": 1}}, "protocol must be a vpc.Protocol")]:
        args = {"scene": scene, "goal": "GBR", "model": run, **kw}
        with pytest.raises(PipelineError, match=says):
            P.plan_then_execute(args.pop("scene"), **args)
    for field, bad in [("epochs", 2.5), ("samples", 1.5), ("restarts", "2"), ("patience", 0.5), ("epochs", True)]:
        with pytest.raises(PlanningError, match=f"{field} must be a whole number"):
            P.plan_then_execute(scene, goal="GBR", model=run, protocol=vpc.Protocol(**{field: bad}))
    loaded = vpc.load(run)
    assert vpc.Protocol(epochs=np.int64(2), samples=3.0).resolved(loaded.model).epochs == 2


# --------------------------------------------------------------------------- item 14


class Stop(Exception):
    """Raised where the pipeline would start the simulator: the checks before it passed."""


def test_goal_images_are_checked_against_the_tower_they_show(trained, monkeypatch):
    """Item 14: an all-black goal image was planned and executed without a word, and a goal
    string naming another tower than the image was verified against the string."""
    import warnings

    import numpy as np

    import executor.execution.pipeline as P
    from executor.sim.env import Env
    from executor.errors import PipelineError
    from executor.sim.goal import render_goal_image
    from robots.scene import ALL_COMBOS, Scene

    run, _ = trained
    scene = Scene.sample("test", seed=3)
    env = Env()
    towers = {g: render_goal_image(scene, g, env) for g in ALL_COMBOS}
    env.reset(scene)
    before = env.render()  # the blocks on the table

    def stop(*a, **kw):
        raise Stop

    monkeypatch.setattr(P, "Env", stop)
    with pytest.raises(PipelineError, match="goal='GBR' contradicts the goal image, which shows the tower RGB"):
        P.plan_then_execute(scene, goal="GBR", goal_image=towers["RGB"], model=run)
    for img in (np.zeros((64, 64, 3), np.uint8), before):
        with pytest.warns(P.GoalImageWarning, match="the goal image shows no tower"), pytest.raises(Stop):
            P.plan_then_execute(scene, goal_image=img, model=run)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # agreeing string and image: no warning
        for kw in ({"goal": "GBR"}, {}):
            with pytest.raises(Stop):
                P.plan_then_execute(scene, goal_image=towers["GBR"], model=run, **kw)
    from executor.perception.localise import read_tower

    assert {g: read_tower(img) for g, img in towers.items()} == {g: g for g in ALL_COMBOS}
    assert read_tower(before) is None and read_tower(np.zeros((64, 64, 3), np.uint8)) is None
