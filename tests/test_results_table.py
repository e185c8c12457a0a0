"""The results table cannot drift: README's table and docs/results.md are what
bench/results.py prints from the evaluations' JSON files now."""

import importlib.util
import json
import shutil
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


def _results():
    spec = importlib.util.spec_from_file_location("bench_results", ROOT / "bench" / "results.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


results = _results()


def _copy(tmp_path: Path) -> Path:
    """A root holding copies of README, docs/results.md and every JSON the table reads."""
    for rel in [*results.COMMANDS, "README.md", "docs/results.md"]:
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(ROOT / rel, tmp_path / rel)
    return tmp_path


def _edit(root: Path, rel: str, change) -> None:
    path = root / rel
    d = json.loads(path.read_text())
    change(d)
    path.write_text(json.dumps(d))


def test_readme_and_docs_hold_the_table_the_script_prints_now():
    assert results.stale(ROOT) == [], \
        "run `python bench/results.py --write` and commit README.md and docs/results.md"
    assert (ROOT / "docs" / "results.md").read_text() == results.document(ROOT)
    assert results.readme_block((ROOT / "README.md").read_text()) == results.table(ROOT)


def test_a_changed_result_makes_both_stale(tmp_path):
    root = _copy(tmp_path)
    assert results.stale(root) == []

    def one_less(d):
        grounded = next(e for e in d["executed"] if e["ground"])
        grounded["all"]["success"] = 43 / 45

    _edit(root, "runs/shipped/exec_test_perceived.json", one_less)
    assert len(results.stale(root)) == 2
    assert "43/45 stacked" in results.table(root)
    results.write(root)
    assert results.stale(root) == []


def test_a_baseline_near_the_model_is_said_in_words(tmp_path):
    root = _copy(tmp_path)
    assert "baseline is within" not in results.table(root)
    _edit(root, "runs/baselines_test.json",
          lambda d: d["summary"]["nearest"].update(success=36 / 45))
    assert "**The nearest baseline is within 20 points of the model**" in results.table(root)


@pytest.mark.parametrize("rel", list(results.COMMANDS))
def test_a_missing_result_file_names_itself_and_its_command(tmp_path, rel):
    root = _copy(tmp_path)
    (root / rel).unlink()
    with pytest.raises(results.MissingResult) as e:
        results.table(root)
    assert rel in str(e.value) and results.COMMANDS[rel] in str(e.value)


@pytest.mark.parametrize("rel, drop, says", [
    ("runs/shipped/test_probe.json", lambda d: d.pop("val_start_order_seen"),
     "test_probe.json has no val_start_order_seen"),
    ("runs/baselines_test.json", lambda d: d["summary"]["mean"].pop("success"),
     "baselines_test.json has no summary/mean/success"),
    ("runs/shipped/exec_test_perceived.json", lambda d: d["executed"].pop(),
     "exec_test_perceived.json has no executed entry with ground="),
])
def test_a_missing_field_names_the_file(tmp_path, rel, drop, says):
    root = _copy(tmp_path)
    _edit(root, rel, drop)
    with pytest.raises(results.MissingResult, match=says):
        results.table(root)
