"""bench/planning_loss.py's oracle terms: the mental simulation against the recorded episode."""

import importlib.util
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch

import vpc
from vpc.synthetic import write_synthetic_dataset

BENCH = Path(__file__).parents[1] / "bench"
sys.path.insert(0, str(BENCH))  # the script imports bench/_episodes.py, beside it
spec = importlib.util.spec_from_file_location("planning_loss_bench", BENCH / "planning_loss.py")
bench = importlib.util.module_from_spec(spec)
spec.loader.exec_module(bench)


def test_the_oracle_terms_vanish_on_the_recorded_episode_and_grow_with_a_wrong_one(tmp_path):
    """A rollout that imagines the recorded frames and plans the recorded joints scores ~0 on
    every oracle term; the same rollout judged against another episode scores more on each."""
    ds = vpc.read_dataset(write_synthetic_dataset(tmp_path / "d.h5", n_episodes=2, T=8, image_size=32, seed=1))
    cfg = vpc.VPCConfig.from_preset("tiny", image_size=32, view_size=16, intention="free")
    model = vpc.VPCNetwork.for_data(cfg, ds.joints).eval()
    Tg = 3
    frames = vpc.frames_to_tensor(ds.images[0])[None]
    with torch.no_grad():
        logp = torch.log(model.encode_joints(torch.as_tensor(ds.joints[0], dtype=torch.float32))[None] + 1e-12)
    ro = SimpleNamespace(frame=frames, peripheral=frames, motor_logp=logp)
    with torch.no_grad():
        own = bench.oracle_terms(ro, ds.images[0], ds.joints[0], model, Tg)
        other = bench.oracle_terms(ro, ds.images[1], ds.joints[1], model, Tg)
    assert set(own) == {"oracle_frames", "oracle_frames_blocks", "oracle_motor"}
    assert float(own["oracle_frames"]) == pytest.approx(0.0, abs=1e-6)
    assert float(own["oracle_frames_blocks"]) == pytest.approx(0.0, abs=1e-6)
    assert float(own["oracle_motor"]) < 1e-4  # the softmax code decodes back to within its refs' resolution
    for k in own:
        assert float(other[k]) > float(own[k]) + 1e-6, k


def test_representability_says_which_role_order_each_loss_picks():
    """The perm rows of an episode, in ROLE_ORDERS' order after the encoder: a loss lowest at the
    middle/top swap picks it (and does not beat the swap), one lowest at the encoder beats all;
    perm_follows counts the permuted intentions whose motion builds the permuted tower, and
    perm_imagined_equals_motor those whose last imagined frame shows it."""
    from vpc.model.layout import ROLE_ORDERS

    terms = {k: 0.0 for w in bench.CANDIDATES.values() for k in w}

    def rows(goal, lowest):
        out = []
        for i, pi in enumerate(ROLE_ORDERS):
            tower = "".join(goal[j] for j in pi)
            out.append({**terms, "episode": 0 if goal == "RGB" else 1, "goal": goal,
                        "kind": "encoder" if i == 0 else "perm", "goal_vision": 0.0 if i == lowest else 1.0 + i, "order_wrong": float(tower != goal),
                        "grasp_xy_cm": 2.0 + i, "motor_tower": tower, "imagined_tower": tower if i == lowest else None})
        return out

    swap = ROLE_ORDERS.index((0, 2, 1))
    t = bench.representability(rows("RGB", swap) + rows("BRG", 0))
    seen, unseen = t["seen"], t["unseen"]
    assert seen["perm_follows"] == 1.0 and seen["perm_any_right"] == 1.0
    assert seen["perm_imagined_equals_motor"] == pytest.approx(1 / 6)  # only the lowest row imagines its tower
    c_seen, c_unseen = seen["candidates"]["goal only"], unseen["candidates"]["goal only"]
    assert c_seen["beats_swap"] == 0.0 and c_seen["perm_argmin_order_right"] == 0.0
    assert c_seen["beats_other_bases"] == 1.0  # the swap keeps the base: every other base scores higher
    assert c_unseen["beats_swap"] == 1.0 and c_unseen["perm_argmin_order_right"] == 1.0


def test_rows_from_reproduces_the_table_of_the_run_that_wrote_them(tmp_path, monkeypatch):
    """Re-ranking an earlier run's rows gives that run's tables again, and the new file keeps the
    earlier file's data (RUN is only a label then)."""
    import json

    earlier = Path(__file__).parents[1] / "runs" / "planning_loss" / "shipped_perm_val.json"
    out = tmp_path / "again.json"
    monkeypatch.setattr(sys, "argv", ["planning_loss.py", "again", "--data", "elsewhere.h5",
                                      "--rows-from", str(earlier), "--json", str(out)])
    assert bench.main() == 0
    old, new = json.loads(earlier.read_text()), json.loads(out.read_text())
    assert new["run"] == "again" and new["data"] == old["data"] != "elsewhere.h5"
    assert new["table"] == old["table"] and new["representability"] == old["representability"]


def test_the_role_orders_start_is_the_searchs_own_start(tmp_path):
    """--start role-orders centres the intentions where the default search of a model with the
    layout read-out starts (plan_batch's role-order choice, epochs=0); --start encoder keeps the
    encoder's means."""
    from vpc.planning.problem import prepare

    ds = vpc.read_dataset(write_synthetic_dataset(tmp_path / "d.h5", n_episodes=2, T=8, image_size=32, seed=1))
    cfg = vpc.VPCConfig.from_preset("tiny", image_size=32, view_size=16, intention="amortised", layout_weight=1.0)
    torch.manual_seed(0)
    model = vpc.VPCNetwork.for_data(cfg, ds.joints).eval()
    with torch.no_grad():
        model.layout.linear.weight.normal_()  # places that differ, so the role orders differ
    Tg = cfg.prefix_len
    pb, _ = prepare(model, list(ds.images[:, :Tg]), list(ds.joints[:, :Tg]), list(ds.images[:, -1]),
                    vpc.Protocol(epochs=1, colour_weight=0.0))
    with torch.no_grad():
        q0 = model.intention_start(pb.obs_frames, pb.obs_motor, pb.goal)
        mu, sigma = q0.mu.expand(2, -1).clone(), q0.sigma.expand(2, -1).clone()
        started = bench.search_start(model, pb, mu, sigma, "role-orders")
    plans = vpc.plan_batch(model, ds.images[:2], ds.joints[:2], ds.images[:2, -1], epochs=0, role_orders=True)
    torch.testing.assert_close(started, torch.as_tensor(np.stack([p.mu for p in plans])), atol=1e-5, rtol=1e-5)
    moved = [n for n, p in enumerate(plans) if tuple(p.protocol["role_order"]) != (0, 1, 2)]
    assert moved and all(not torch.allclose(started[n], mu[n]) for n in moved)  # the choice moved a start
    assert torch.equal(bench.search_start(model, pb, mu, sigma, "encoder"), mu)
    without = vpc.VPCNetwork.for_data(vpc.VPCConfig.from_preset("tiny", image_size=32, view_size=16, layout_weight=0.0),
                                      ds.joints)
    with pytest.raises(SystemExit, match="layout read-out"):
        bench.search_start(without, pb, mu, sigma, "role-orders")
