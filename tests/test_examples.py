"""Every script in examples/ runs, at a small scale, so that none of them rots."""

import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def run_example(name, *args, cwd):
    env = dict(os.environ, MUJOCO_GL="egl", OMP_NUM_THREADS="1")
    r = subprocess.run([sys.executable, str(ROOT / "examples" / name), *args], cwd=cwd, env=env,
                       capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stderr[-3000:]
    return r.stdout


def test_check_a_plan(tmp_path):
    out = run_example("check_a_plan.py", cwd=tmp_path)
    assert "NOT FEASIBLE" in out and "after make_feasible: ok" in out


def test_view_in_meshcat(tmp_path):
    out = run_example("view_in_meshcat.py", str(tmp_path / "r.html"), cwd=tmp_path)
    assert (tmp_path / "r.html").stat().st_size > 1_000_000 and "stacked" in out


def test_plan_then_execute(tmp_path, tiny_run):
    out = run_example("plan_then_execute.py", "--run", str(tiny_run), "--fast", "--out",
                      str(tmp_path / "o"), cwd=tmp_path)
    assert "success:" in out and (tmp_path / "o" / "replay.html").exists()


def test_train_and_evaluate(tmp_path):
    out = run_example("train_and_evaluate.py", "--train", "2", "--test", "1", "--epochs", "1",
                      "--plan-epochs", "1", "--out", str(tmp_path / "o"), cwd=tmp_path)
    assert "success" in out and (tmp_path / "o" / "run" / "checkpoint.pt").exists()
