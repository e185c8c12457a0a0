"""plan_then_execute end to end with a tiny model trained here, the run CLI, and its errors."""

import json
import subprocess
import sys
from types import SimpleNamespace
from pathlib import Path

import numpy as np
import pytest

import vpc
from executor.app.figures import save_result_figures
from executor.app.viewer import save_replay
from executor.execution.pipeline import ExecuteOptions, PipelineError, plan_then_execute
from executor.sim.collect import collect
from robots.scene import Scene

FAST = vpc.Protocol(epochs=2, samples=2, restarts=1)


def test_plan_then_execute_end_to_end(tiny_run, tmp_path):
    scene = Scene.sample("test", seed=3)
    res = plan_then_execute(scene, goal="GBR", model=tiny_run, protocol=FAST,
                            options=ExecuteOptions(execute_infeasible=True))
    assert res.plan.joints.shape == (50, 8) and res.planned.q.shape == (50, 8)
    assert np.allclose(res.planned.q[:5], res.planned.q[0], atol=1e-3)  # observed prefix
    assert res.trajectory is not None and res.report is not None and res.executed
    assert res.rollout is not None and len(res.rollout.times) > 100
    assert isinstance(res.outcome.success, bool) and res.outcome.reason
    assert set(res.timings) >= {"observe", "goal", "plan", "feasible", "execute", "verify"}
    assert res.attention["centre_baseline_mean_px"] > 0
    j = res.to_json()
    json.dumps(j)
    assert j["goal"] == "GBR" and j["kinematics"]["summary"]
    figs = save_result_figures(res, tmp_path / "figs")
    assert any(p.name == "simulation.png" for p in figs) and all(p.exists() for p in figs)
    page = save_replay(res, tmp_path / "replay.html")
    assert page.stat().st_size > 1_000_000


def test_infeasible_plan_is_refused(tiny_run, monkeypatch):
    import executor.execution.pipeline as P

    real = vpc.plan

    def bad_plan(*a, **k):
        p = real(*a, **k)
        p.joints = np.array(p.joints, copy=True)
        p.joints[20:30, 3] = -0.01  # joint 4 beyond its upper limit (-0.0698 rad)
        return p

    monkeypatch.setattr(vpc, "plan", bad_plan)
    monkeypatch.setattr(P, "make_feasible", lambda traj, scene, dt, **kw: (traj.resample(dt), P.check(traj.resample(dt), scene)))
    res = plan_then_execute(Scene.sample("test", seed=3), goal="RGB", model=tiny_run, protocol=FAST)
    assert not res.executed and res.rollout is None and not res.outcome.success
    assert "not executed" in res.outcome.reason and "NOT FEASIBLE" in res.outcome.reason
    assert res.report.of_kind("joint_limit")


def test_bad_input(tiny_run):
    scene = Scene.sample("test", seed=3)
    with pytest.raises(ValueError, match="unknown goal"):
        plan_then_execute(scene, goal="RGX", model=tiny_run)
    with pytest.raises(PipelineError, match="uint8"):
        plan_then_execute(scene, goal_image=np.zeros((32, 32, 3), np.uint8), model=tiny_run)
    with pytest.raises(PipelineError, match="no checkpoint"):
        plan_then_execute(scene, goal="RGB", model="/nonexistent/run")
    with pytest.raises(PipelineError, match="goal"):
        plan_then_execute(scene, model=tiny_run)
    with pytest.raises(PipelineError, match="given plan"):
        plan_then_execute(scene, goal="RGB", model=tiny_run, plan=SimpleNamespace(joints=np.zeros((10, 8))))
    with pytest.raises(PipelineError, match=r"pass options=ExecuteOptions\(ground=False\)"):
        plan_then_execute(scene, goal="RGB", model=tiny_run, ground=False)  # a switch of the options
    with pytest.raises(TypeError, match="groud"):
        plan_then_execute(scene, goal="RGB", model=tiny_run, groud=False)


def test_run_cli(tiny_run, tmp_path):
    root = Path(__file__).resolve().parents[1]
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "executor.app.cli", "run", "--goal", "BRG", "--seed", "3",
           "--run", str(tiny_run), "--out", str(out), "--plan-epochs", "2", "--samples", "2",
           "--restarts", "1", "--quiet", "--execute-infeasible"]
    r = subprocess.run(cmd, cwd=root, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    res = json.loads((out / "result.json").read_text())
    assert res["goal"] == "BRG" and (out / "replay.html").exists() and (out / "figures").is_dir()
    bad = subprocess.run([sys.executable, "-m", "executor.app.cli", "run", "--goal", "RRB", "--out",
                          str(tmp_path / "bad")], cwd=root, capture_output=True, text=True)
    assert bad.returncode == 2 and len(bad.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "bad").exists()
    missing = subprocess.run([sys.executable, "-m", "executor.app.cli", "run", "--goal", "RGB",
                              "--run", str(tmp_path / "nothing"), "--out", str(tmp_path / "m")],
                             cwd=root, capture_output=True, text=True)
    assert missing.returncode == 2 and "no checkpoint" in missing.stderr


def test_eval_execute_cli(tiny_run, tmp_path):
    root = Path(__file__).resolve().parents[1]
    data = tmp_path / "test.h5"
    collect("test", 1, 5, data, workers=1, progress=False)
    out = tmp_path / "eval.json"
    cmd = [sys.executable, "-m", "executor.app.cli", "eval", "--run", str(tiny_run), "--data", str(data),
           "--json", str(out), "--epochs", "2", "--samples", "2", "--restarts", "1",
           "--execute", "--ground", "both", "--no-progress", "--threads", "1"]
    r = subprocess.run(cmd, cwd=root, capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stderr[-2000:]
    doc = json.loads(out.read_text())
    assert len(doc["executed"]) == 2 and {e["ground"] for e in doc["executed"]} == {False, True}
    row = doc["executed"][0]["rows"][0]
    assert {"success", "reason", "picks", "order_right", "attention_mean_px"} <= set(row)
    # one plan per episode, executed with and without grounding (a paired ablation)
    again = doc["executed"][1]["rows"][0]
    assert again["plan_seconds"] < 0.05 < row["plan_seconds"]
    assert again["attention_mean_px"] == row["attention_mean_px"] and again["picks"] == row["picks"]
    assert "success" in r.stdout and "centre px" in r.stdout
    # the plain evaluation carries the task's scores too (the executor's CLI gives it the FK)
    planned = doc["runs"][0]["episodes"][0]
    assert isinstance(planned["order"], bool) and isinstance(planned["picks"], list)
    assert "order seen" in r.stdout and "grasp xy cm" in r.stdout
