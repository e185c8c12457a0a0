"""bench/warm_start.py: the role encoder's warm start alone, with and without the colour permutation."""

import importlib.util
import json
from pathlib import Path

import pytest

from vpc.synthetic import write_synthetic_dataset

spec = importlib.util.spec_from_file_location("warm_start", Path(__file__).parents[1] / "bench" / "warm_start.py")
warm_start = importlib.util.module_from_spec(spec)
spec.loader.exec_module(warm_start)

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def test_both_settings_per_seed_and_the_read_out_in_cm(tmp_path, capsys):
    """One row per (permute, seed), in the order off then on, each with the read-out's RMS per
    role on the training split and the validation split's seen orders (the synthetic splits hold
    the same orders, so none is unseen), and the JSON holds the same rows."""
    train = write_synthetic_dataset(tmp_path / "train.h5", n_episodes=4, T=8, seed=1)
    val = write_synthetic_dataset(tmp_path / "val.h5", n_episodes=3, T=8, seed=2)
    out = tmp_path / "ws.json"
    assert warm_start.main(["--data", str(train), "--val", str(val), "--seeds", "0", "--steps", "2",
                            "--threads", "1", "--json", str(out)]) == 0
    rows = json.loads(out.read_text())["rows"]
    assert [(r["permute"], r["seed"]) for r in rows] == [(False, 0), (True, 0)]
    for r in rows:
        assert r["train"]["n"] == 4 and r["val_seen"]["n"] == 3 and r["val_unseen"]["n"] == 0
        assert len(r["val_seen"]["base_middle_top_cm"]) == 3 and r["val_seen"]["rms_cm"] > 0
    text = capsys.readouterr().out
    assert "warm start | off | 0 |" in text and "warm start | on | 0 |" in text
