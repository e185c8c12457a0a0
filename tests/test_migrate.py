"""The one migration path (vpc.model.migrate): every committed run's config and checkpoint go
through it; older formats upgrade to the current one or are refused by name, and the shims it
replaced are gone."""

from __future__ import annotations

import json
import re
import subprocess
from pathlib import Path

import pytest
import torch

import vpc
from vpc.config import VPCConfig
from vpc.errors import ConfigError
from vpc.model.checkpoint import read_checkpoint
from vpc.model.migrate import (FORMAT_VERSION, V1_BEFORE_FIELD, VERSION_KEY, UnmigratableRunError,
                               config_file_dict, read_config_file, upgrade_checkpoint, upgrade_config)
from vpc.synthetic import write_synthetic_dataset
from vpc.training.loop import run_config

ROOT = Path(__file__).resolve().parents[1]
FIXTURE = Path(__file__).parent / "fixtures" / "format1_config.json"  # config.json of a format-1 run

#: The committed runs that cannot be upgraded, and why: their role encoder tells the base apart
#: by the deleted "still" cue (role_cues="still", or absent: they predate the field).
UNMIGRATABLE = {
    "runs/long_roles": "role_cues",
    "runs/sweep_recipe/anneal": "role_cues",
    "runs/sweep_recipe/base": "role_cues",
    "runs/sweep_recipe/batch5": "role_cues",
    "runs/sweep_recipe/data1200": "role_cues",
    "runs/sweep_recipe/data300": "role_cues",
    "runs/sweep_recipe/motor30": "role_cues",
    "runs/sweep_recipe/nofb": "role_cues",
}


def _tracked(name: str) -> list[str]:
    """The committed files ``runs/**/<name>`` (every such file where the tree is no git checkout)."""
    try:
        out = subprocess.run(["git", "ls-files", f"runs/*{name}"], cwd=ROOT, capture_output=True, text=True,
                             check=True)
        return out.stdout.split()
    except (OSError, subprocess.CalledProcessError):
        return sorted(str(p.relative_to(ROOT)) for p in ROOT.glob(f"runs/**/{name}"))


@pytest.mark.parametrize("path", _tracked("config.json"))
def test_every_committed_config_upgrades_or_is_refused_by_name(path):
    run = str(Path(path).parent)
    d = json.loads((ROOT / path).read_text())
    if run in UNMIGRATABLE:
        with pytest.raises(UnmigratableRunError, match=rf"^{re.escape(run)}: cannot be upgraded: "
                                                        rf"{UNMIGRATABLE[run]}.*Retrain it"):
            read_config_file(d, run)
        return
    cfg = read_config_file(d, run)
    assert cfg.has_data and cfg.replace() == cfg  # a valid current config
    for k, v in d.items():  # every stored field keeps its value (the version is the file's, not a field)
        if k not in ("role_cues", VERSION_KEY):
            assert cfg.to_dict()[k] == v, k
    for k, v in V1_BEFORE_FIELD.items():  # a field the run predates reads as the run trained
        if k not in d and k != "role_cues":
            assert getattr(cfg, k) == v, k


def test_the_unmigratable_list_names_only_committed_runs():
    runs = {str(Path(p).parent) for p in _tracked("config.json")}
    assert set(UNMIGRATABLE) <= runs


@pytest.mark.parametrize("path", _tracked("checkpoint.pt"))
def test_every_committed_checkpoint_reads_through_the_migration(path):
    run = str(Path(path).parent)
    if run in UNMIGRATABLE:
        with pytest.raises(UnmigratableRunError, match=re.escape(run)):
            read_checkpoint(ROOT / path)
        return
    ck = read_checkpoint(ROOT / path)
    assert ck["format_version"] == FORMAT_VERSION
    assert VPCConfig.from_dict(ck["config"]).to_dict() == ck["config"]
    for g in (ck["optimizer"] or {}).get("param_groups", []):
        assert "base_lr" in g


def test_the_shipped_checkpoint_loads_to_the_same_network_as_its_stored_weights():
    """vpc.load (through the migration) against the stored config and weights read directly:
    the migration drops role_cues='goal', adds the periphery the run had (the view's size), the
    colour weight's start it had (the first epoch), its warm start on unpermuted frames and
    windows up to the whole image placed through a tanh, no central term, no change weight, no hue jitter and role-ordered places, changes nothing else, and both networks give the same outputs on a fixed input."""
    raw = torch.load(ROOT / "runs/shipped/checkpoint.pt", map_location="cpu", weights_only=True)
    assert raw["format_version"] == 1 and raw["config"]["role_cues"] == "goal"
    loaded = vpc.load(ROOT / "runs/shipped")
    stored = {**{k: v for k, v in raw["config"].items() if k != "role_cues"},
              "periphery_factor": 1, "vision_colour_after_epochs": 0, "layout_pretrain_permute": False,
              "max_zoom": 1.0, "attention_place": "tanh", "central_weight": 0.0, "vision_change_weight": 0.0,
              "central_moves_window": False, "attention_restart_epoch": 0, "hue_jitter_deg": 0.0,
              "role_inference": False}
    assert loaded.config.to_dict() == stored
    direct = vpc.VPCNetwork(VPCConfig.from_dict(stored))
    direct.load_state_dict(raw["model"])
    direct.eval()
    cfg = loaded.config
    gen = torch.Generator().manual_seed(0)
    frames = torch.rand(2, 8, 3, cfg.image_size, cfg.image_size, generator=gen) * 2 - 1
    joints = torch.stack([torch.tensor(cfg.motor_range)[:, 0]] * 8)[None].repeat(2, 1, 1)
    outs = []
    for model in (loaded.model, direct):
        with torch.no_grad():
            motor = model.encode_joints(joints)
            mu, _ = model.intention.encoder(frames[:, cfg.prefix_len - 1], frames[:, -1], motor[:, :cfg.prefix_len])
            ro = model.rollout(mu, 8, frames[:, : cfg.prefix_len], motor[:, : cfg.prefix_len])
        outs.append((mu, ro.frame, ro.motor_logp))
    for a, b in zip(*outs):
        assert torch.equal(a, b)
    assert outs[0][1].abs().sum() > 0  # a real output, not zeros


def test_a_config_written_by_format_1_migrates_to_an_equal_config():
    """The config.json of a run trained by the format-1 code (the shipped recipe as it was then,
    the colour weight from the first epoch) reads as the same config that recipe gives now, so
    --resume continues it under an equal config."""
    d = json.loads(FIXTURE.read_text())
    assert VERSION_KEY not in d and d["role_cues"] == "goal" and d["preset"] == "shipped"
    cfg = read_config_file(d, FIXTURE)
    now = VPCConfig.from_preset("shipped", layout_pretrain_permute=False, vision_colour_after_epochs=0).with_data(d["n_sequences"], d["seq_len"], d["motor_range"],
                                                     d["motor_sigma"])
    assert cfg == now and cfg.diff(now) == []
    # role_cues is gone; periphery_factor (added in format 3) is 1, the periphery the run had,
    # vision_colour_after_epochs (format 4) 0, the weight from the first epoch as it trained, and
    # layout_pretrain_permute (format 5) False, the warm start on the frames as recorded, and
    # max_zoom (format 6) 1, windows up to the whole image, attention_place (format 7) tanh,
    # central_weight (format 8) 0, no term for the central image, and vision_change_weight
    # (format 9) 0, moving and still block pixels alike, and central_moves_window (format 10)
    # False, which changes nothing without the central term, and attention_restart_epoch (format
    # 11) 0, the head never restarted, hue_jitter_deg (format 12) 0, the frames as recorded, and
    # role_inference (format 13) False, the roles encoded
    assert cfg.to_dict() == {**{k: v for k, v in d.items() if k != "role_cues"}, "periphery_factor": 1,
                             "vision_colour_after_epochs": 0, "layout_pretrain_permute": False,
                             "max_zoom": 1.0, "attention_place": "tanh", "central_weight": 0.0,
                             "vision_change_weight": 0.0, "central_moves_window": False,
                             "attention_restart_epoch": 0, "hue_jitter_deg": 0.0, "role_inference": False}
    assert read_config_file(config_file_dict(cfg), "new") == cfg  # the current format round-trips


def _as_format_1(run: Path) -> None:
    """Rewrite a run directory as the format-1 code wrote it: format_version 1, the config with
    role_cues='goal', config.json without the version, optimiser groups without base_lr."""
    ck_path = run / "checkpoint.pt"
    ck = torch.load(ck_path, weights_only=False)
    ck["format_version"] = 1
    ck["config"] = {**ck["config"], "role_cues": "goal"}
    for g in ck["optimizer"]["param_groups"]:
        del g["base_lr"]
    torch.save(ck, ck_path)
    d = json.loads((run / "config.json").read_text())
    assert d.pop(VERSION_KEY) == FORMAT_VERSION
    (run / "config.json").write_text(json.dumps({**d, "role_cues": "goal"}))


def test_resume_of_a_format_1_run(tmp_path):
    """A format-1 run resumes (same config, the optimiser's rates restored) and is written in
    the current format from then on; it trains to the same weights as a run never downgraded."""
    data = write_synthetic_dataset(tmp_path / "train.h5", n_episodes=4, T=10, seed=0)
    cfg = VPCConfig.from_preset("tiny", batch_size=2, encoder="roles", encoder_channels=(4, 4))
    old, same = tmp_path / "old", tmp_path / "same"
    for run in (old, same):
        vpc.train(data, run, cfg, epochs=1, progress=False)
    _as_format_1(old)
    assert read_checkpoint(old)["optimizer"]["param_groups"][0]["base_lr"] == cfg.lr
    assert run_config(old) == run_config(same)
    for run in (old, same):
        vpc.train(data, run, run_config(run), epochs=2, resume=True, progress=False)
    a, b = read_checkpoint(old), read_checkpoint(same)
    raw = torch.load(old / "checkpoint.pt", weights_only=True)
    assert raw["format_version"] == FORMAT_VERSION and "role_cues" not in raw["config"]
    assert json.loads((old / "config.json").read_text())[VERSION_KEY] == FORMAT_VERSION
    assert a["epoch"] == 2 and all(torch.equal(a["model"][k], b["model"][k]) for k in a["model"])


def test_an_export_writes_the_current_format(tmp_path):
    """vpc.training.export writes the checkpoint and config.json in the current format, and the
    export loads to the run's config."""
    from vpc.training.export import export_run

    data = write_synthetic_dataset(tmp_path / "train.h5", n_episodes=4, T=10, seed=0)
    vpc.train(data, tmp_path / "run", VPCConfig.from_preset("tiny", batch_size=2), epochs=1, progress=False)
    _as_format_1(tmp_path / "run")
    export_run(tmp_path / "run", tmp_path / "out")
    stored = json.loads((tmp_path / "out" / "config.json").read_text())
    assert stored[VERSION_KEY] == FORMAT_VERSION and "role_cues" not in stored
    assert read_config_file(stored, "out") == vpc.load(tmp_path / "out").config == run_config(tmp_path / "run")
    assert torch.load(tmp_path / "out" / "checkpoint.pt", weights_only=True)["format_version"] == FORMAT_VERSION


def test_a_format_9_config_with_the_central_term_keeps_its_window_gradient():
    """Format 10 added central_moves_window: a format-9 run trained with the central term had its
    target glimpse move the window (True); one without the term reads the default (False)."""
    base = config_file_dict(VPCConfig.from_preset("tiny"))
    base.pop(VERSION_KEY)
    base.pop("central_moves_window")
    assert upgrade_config({**base, "central_weight": 1.0}, 9, "runs/x").central_moves_window is True
    assert upgrade_config(dict(base), 9, "runs/x").central_moves_window is False


def test_unknown_versions_and_incomplete_configs_are_named():
    d = VPCConfig.from_preset("tiny").to_dict()
    with pytest.raises(UnmigratableRunError, match=f"runs/x: format version {FORMAT_VERSION + 1}.*newer version"):
        upgrade_config(d, FORMAT_VERSION + 1, "runs/x")
    with pytest.raises(UnmigratableRunError, match="runs/x: format version 0.*damaged"):
        upgrade_checkpoint({"format_version": 0, "config": d}, "runs/x")
    with pytest.raises(ConfigError, match="missing config field.*lr.*migrate.upgrade_config"):
        VPCConfig.from_dict({k: v for k, v in d.items() if k != "lr"})
    with pytest.raises(ConfigError, match="unknown config field.*role_cues"):
        upgrade_config({**d, "role_cues": "goal"}, FORMAT_VERSION, "runs/x")
    old = {k: v for k, v in d.items() if k not in V1_BEFORE_FIELD and k != "teacher_weight_start"}
    up = upgrade_config({**old, "teacher_weight": 0.2}, 1, "runs/x")
    assert up.encoder == "conv" and up.memory_init == "grey" and up.optimizer == "adam"
    assert up.teacher_weight_start == 0.2 and up.teacher_weight_at(0) == up.teacher_weight_at(50) == 0.2
    with pytest.raises(UnmigratableRunError, match="runs/x: cannot be upgraded: role_cues is absent"):
        upgrade_config({**old, "encoder": "roles"}, 1, "runs/x")
    nameless = {"format_version": 1, "config": d, "optimizer": {"state": {}, "param_groups": [{"lr": 1e-3}]}}
    with pytest.raises(UnmigratableRunError, match=r"runs/x: cannot be upgraded: optimizer parameter group\(s\) \[0\]"):
        upgrade_checkpoint(nameless, "runs/x")


SHIMS = {
    "SAVED_BEFORE": "the defaults of old configs",
    "allow_joint_drift": "resuming onto another joint hash",
    'setdefault("base_lr"': "optimiser groups without base_lr",
    '"n_sequences" in d': "guessing that a dict is a saved config",
    "role_cues": "the deleted role cue",
}


def test_the_shims_are_gone_outside_the_migration():
    hits = [f"{p.relative_to(ROOT)}: {s} ({why})" for p in sorted((ROOT / "vpc").rglob("*.py"))
            if p.name != "migrate.py" for s, why in SHIMS.items() if s in p.read_text()]
    assert hits == []
    assert "--allow-joint-drift" not in (ROOT / "vpc" / "cli.py").read_text()


def test_a_format_2_config_gets_the_periphery_it_was_trained_with():
    """Format 2 predates periphery_factor: it reads as 1 (the paper's periphery), and a config
    with another periphery round-trips in the current format."""
    cfg = VPCConfig.from_preset("tiny")
    d = {k: v for k, v in cfg.to_dict().items() if k != "periphery_factor"}
    assert upgrade_config(d, 2, "runs/x") == cfg and cfg.periphery_factor == 1
    coarse = cfg.replace(periphery_factor=2)
    assert read_config_file(config_file_dict(coarse), "new") == coarse
