"""bench/probe_curve.py: runs' validation probe rows side by side, epoch by epoch."""

import importlib.util
import json
from pathlib import Path

import pytest

spec = importlib.util.spec_from_file_location("probe_curve", Path(__file__).parents[1] / "bench" / "probe_curve.py")
probe_curve = importlib.util.module_from_spec(spec)
spec.loader.exec_module(probe_curve)


def _run(root: Path, name: str, rows: list[dict]) -> str:
    (root / name).mkdir()
    (root / name / "probe.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    return str(root / name)


def test_three_runs_side_by_side_on_the_first_runs_epochs(tmp_path, capsys):
    a = _run(tmp_path, "a", [{"epoch": 10, "val_start_order": 0.9, "val_start_order_unseen": 2 / 3,
                              "val_start_grasp_xy_cm": 3.456}, {"epoch": 20, "val_start_order": 1.0}])
    b = _run(tmp_path, "b", [{"epoch": 10, "val_start_order": 0.8, "val_start_grasp_xy_cm": 2.0}])
    c = _run(tmp_path, "c", [{"epoch": 20, "val_start_order": 0.5}])
    assert probe_curve.main([a, b, c]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].startswith("epoch | order: a / b / c | unseen orders: a / b / c")
    assert lines[2].startswith("10 | 90 % / 80 % / - | 67 % / - / - | 3.46 cm / 2.00 cm / -")
    assert lines[3].startswith("20 | 100 % / - / 50 %") and len(lines) == 4


def test_one_run_or_a_run_without_probe_rows_is_one_error(tmp_path):
    a = _run(tmp_path, "a", [{"epoch": 1}])
    with pytest.raises(SystemExit):
        probe_curve.main([a])
    with pytest.raises(SystemExit, match="probe.jsonl does not exist: train the run with --probe-every"):
        probe_curve.main([a, str(tmp_path / "none")])


def test_the_unseen_orders_layout_is_the_rows_own_or_follows_from_all_and_seen(tmp_path, capsys):
    """A row with val_start_layout_cm_unseen shows it; an older row gets it from the RMS over all
    and over the seen episodes (N a^2 = n_s s^2 + n_u u^2); a row without the read-out shows -."""
    assert probe_curve.unseen_layout_cm({"val_start_layout_cm_unseen": 1.5}) == 1.5
    # 14 seen at 1 cm, 6 unseen at 3 cm: all = sqrt((14 + 54) / 20)
    row = {"val_start_layout_cm": ((14 * 1 + 6 * 9) / 20) ** 0.5, "val_start_layout_cm_seen": 1.0,
           "val_start_n": 20, "val_start_n_seen": 14, "val_start_n_unseen": 6}
    assert probe_curve.unseen_layout_cm(row) == pytest.approx(3.0)
    assert probe_curve.unseen_layout_cm({"val_start_order": 1.0}) is None
    a = _run(tmp_path, "a", [{"epoch": 10, **row}])
    b = _run(tmp_path, "b", [{"epoch": 10, "val_start_order": 1.0}])
    assert probe_curve.main([a, b]) == 0
    assert capsys.readouterr().out.splitlines()[2].split(" | ")[6] == "3.00 cm / -"


def test_the_attention_column_is_the_window_over_the_centre_distance(tmp_path, capsys):
    a = _run(tmp_path, "a", [{"epoch": 10, "val_start_attention_px": 8.0, "val_start_centre_px": 16.0}])
    b = _run(tmp_path, "b", [{"epoch": 10, "val_start_order": 1.0}])  # an older row: no distances
    assert probe_curve.main([a, b]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].endswith("| window / centre to TCP: a / b") and lines[2].endswith("| 0.50 / -")
