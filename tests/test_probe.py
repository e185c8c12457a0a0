"""The planning-quality probe (issue 10): task metrics of a plan, references, the CLI."""

from __future__ import annotations

import json

import numpy as np
import pytest

import vpc
from executor.app.cli import main
from executor.evaluation.probe import ProbeSet, colour_kept, motor_references, plan_metrics, summarise

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def test_demonstrations_score_as_perfect_plans(tiny_run):
    ds = vpc.read_dataset(tiny_run.parent / "train.h5")
    ps = ProbeSet.from_dataset(ds, 2)
    rows = [plan_metrics(ps.joints[i], ps.blocks0[i], ps.goals[i]) for i in range(2)]
    s = summarise(rows)
    assert s["order"] == 1.0 and s["two_grasps"] == 1.0
    assert s["grasp_xy_cm"] < 0.5 and s["grasp_z_cm"] < 0.5 and s["release_xy_cm"] < 2.0
    # the same joints against another layout: the grasps miss it
    wrong = plan_metrics(ps.joints[0], ps.blocks0[0] + [0.1, 0.0, 0.0], ps.goals[0])
    assert np.nanmin(wrong["grasp_xy_cm"]) > 9.0


def test_colour_kept_reads_the_block_colours():
    true = np.full((2, 16, 16, 3), 90, np.uint8)  # grey table
    true[:, 2:6, 2:6] = (200, 30, 30)  # red block, 16 px
    true[:, 8:12, 2:6] = (30, 200, 30)
    true[:, 2:6, 8:12] = (30, 30, 200)
    assert colour_kept(true, true) == 1.0
    grey = true.copy()
    grey[:, 2:6, 2:6] = grey[:, 8:12, 2:6] = grey[:, 2:6, 8:12] = 87  # same brightness, no colour
    assert colour_kept(grey, true) == 0.0
    half = true.copy()
    half[:, 2:4, 2:6] = 90  # half the red block lost
    assert colour_kept(half, true) == pytest.approx((0.5 + 1 + 1) / 3)
    moved = grey.copy()
    moved[:, 2:6, 2:6] = (200, 30, 30)  # the red block drawn at its place ...
    moved[:, 8:12, 10:14] = (30, 200, 30)  # ... the green one 8 px from where it is
    assert colour_kept(moved, true) == pytest.approx(1 / 3)
    assert colour_kept(moved, true, near=8) == pytest.approx(2 / 3)
    with pytest.raises(ValueError, match="differ in shape"):
        colour_kept(true[:1], true)


def test_motor_references(tiny_run):
    ds = vpc.read_dataset(tiny_run.parent / "train.h5")
    model = vpc.load(tiny_run).model
    refs = motor_references(model, ds.joints)
    assert 0 <= refs["ref_time_mean"] < refs["ref_constant"]
    assert refs["ref_copy_previous"] > 0


def test_probe_cli_and_train_flag(tiny_run, tmp_path, capsys):
    data = str(tiny_run.parent / "train.h5")
    out = tmp_path / "probe.json"
    rc = main(["probe", "--run", str(tiny_run), "--train", data, "--val", data, "--episodes", "2",
               "--plan-epochs", "1", "--samples", "2", "--json", str(out)])
    assert rc == 0
    row = json.loads(out.read_text())
    for key in ("ref_time_mean", "motor_own_closed_loop", "own_order", "own_grasp_xy_cm", "own_dtw",
                "swap_follows", "swap_encoder_follows", "val_start_order", "own_colour_kept",
                "val_start_colour_kept", "val_er_order", "val_er_order_seen", "val_er_dtw",
                "own_attention_px", "own_centre_px", "val_start_attention_px", "val_start_centre_px"):
        assert key in row, key
    # distances in pixels of a 64 px image: the fixed centre is within the image's diagonal
    assert 0 < row["val_start_centre_px"] < 64 * 2 ** 0.5 and 0 <= row["val_start_attention_px"] < 64 * 2 ** 0.5
    rc = main(["train", "--data", data, "--preset", "tiny", "--epochs", "1", "--out", str(tmp_path / "r"),
               "--probe-every", "1"])
    assert rc == 2 and "--probe-data" in capsys.readouterr().err
    assert not (tmp_path / "r").exists()
    rc = main(["train", "--data", data, "--preset", "tiny", "--epochs", "1", "--out", str(tmp_path / "r"),
               "--probe-every", "1", "--probe-data", data, "--probe-episodes", "2", "--no-progress"])
    assert rc == 0
    rows = (tmp_path / "r" / "probe.jsonl").read_text().splitlines()
    assert len(rows) == 1 and json.loads(rows[0])["epoch"] == 1
