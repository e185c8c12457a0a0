"""Upgrading saved runs to this code's format: the one place that knows older formats.

Every checkpoint stores ``format_version`` and every run's ``config.json`` stores it beside
the config's fields (a ``config.json`` without it is version 1). Reading either goes through
:func:`upgrade_checkpoint` or :func:`upgrade_config`, which apply the upgrade steps from the
stored version to :data:`FORMAT_VERSION` in order; the rest of the code reads only the current
format, so a field added to :class:`vpc.config.VPCConfig` comes with a step here (and a bump of
:data:`FORMAT_VERSION`), never with a default that guesses whether a config is an old one.

The versions:

1. The config may lack fields that were added while version 1 was written: each reads as the
   behaviour the run had before the field existed (:data:`V1_BEFORE_FIELD`;
   ``teacher_weight_start`` is then ``teacher_weight``: a fixed blend). It has a
   ``role_cues`` field (absent: ``"still"``). The optimiser's parameter groups may lack
   ``base_lr`` (the learning rate before the warm-up's scaling), which is then the group's
   configured rate.
2. Every config field is stored, ``role_cues`` is gone (the role encoder reads the roles from
   the goal frame, what ``role_cues="goal"`` did), and every parameter group has ``base_lr``.
3. The config has ``periphery_factor`` (absent before: the peripheral image at the view's
   resolution, ``periphery_factor = 1``).
4. The config has ``vision_colour_after_epochs`` (absent before: the colour weight from the
   first epoch, ``0``).
5. The config has ``layout_pretrain_permute`` (absent before: the encoder's warm start on the
   frames as recorded, ``False``).
6. The config has ``max_zoom`` (absent before: windows up to the whole image, ``1.0``).
7. The config has ``attention_place`` (absent before: the window placed through a tanh,
   ``"tanh"``).
8. The config has ``central_weight`` (absent before: no term for the central image, ``0.0``).
9. The config has ``vision_change_weight`` (absent before: the block pixels weigh alike in L_v,
   moving or not, ``0.0``).
10. The config has ``central_moves_window`` (absent before: the central term's target glimpse
    passed its gradient to the window's place, ``True`` where ``central_weight > 0``; without the
    term the field changes nothing and reads ``False``, the default).
11. The config has ``attention_restart_epoch`` (absent before: the attention head trained from
    the first epoch on, never restarted, ``0``).
12. The config has ``hue_jitter_deg`` (absent before: the frames trained as recorded, ``0.0``).
13. The config has ``role_inference`` (absent before: the encoder read role-ordered places from
    the scene and the goal, ``False``).

A run that cannot be upgraded (a behaviour its weights need was deleted) raises
:class:`UnmigratableRunError` naming the run, the field, why and what to do.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Callable

from ..config import VPCConfig
from ..errors import UnmigratableRunError

#: The format this code writes; every older one is upgraded to it on reading.
FORMAT_VERSION = 13

#: Version 1's fields that a config saved before them lacks, and the value that reproduces the
#: behaviour of such a run (the training lever off, the paper's setting, the encoder it had).
V1_BEFORE_FIELD: dict[str, Any] = dict(
    encoder="conv", lr_encoder=0.0, motor_weight=1.0, vision_colour_weight=0.0, layout_weight=0.0,
    layout_pretrain_steps=0, layout_pretrain_lr=2e-3, optimizer="adam", warmup_updates=0,
    feedback_grad=True, teacher_anneal_epochs=0, autocast_bf16=False, memory_init="grey",
    role_cues="still",
)

__all__ = ["FORMAT_VERSION", "V1_BEFORE_FIELD", "VERSION_KEY", "UnmigratableRunError", "config_file_dict",
           "read_config_file", "upgrade_checkpoint", "upgrade_config"]

#: The key of the format version in a run's ``config.json``.
VERSION_KEY = "format_version"


def _v1_to_v2_config(d: dict[str, Any], source: str) -> dict[str, Any]:
    """Fill the fields a version-1 config predates and drop ``role_cues``; refuse a role
    encoder that told the roles apart by the "still" cue (its weights are of another shape
    and its behaviour is deleted)."""
    how = f"role_cues is {d['role_cues']!r}" if "role_cues" in d else "role_cues is absent (the run predates it: 'still')"
    d = {**V1_BEFORE_FIELD, "teacher_weight_start": d.get("teacher_weight", 0.1), **d}
    if d.pop("role_cues") != "goal" and d["encoder"] == "roles":
        raise UnmigratableRunError(
            f"{source}: cannot be upgraded: {how}: its role encoder tells the base "
            "apart as the block that stays between the two frames, a behaviour this code deleted (the roles "
            "are read from the goal frame, what role_cues='goal' did, with weights of another shape). "
            "Retrain it (vpc-stack train --recipe shipped ...), or load it with a commit from before the "
            "deletion (git log -S role_cues -- vpc/config.py)"
        )
    return d


def _v1_to_v2_checkpoint(ck: dict[str, Any], source: str) -> dict[str, Any]:
    """Upgrade the config, and give every optimiser parameter group its ``base_lr``."""
    ck = {**ck, "config": _v1_to_v2_config(ck["config"], source)}
    opt = ck.get("optimizer")
    if opt is not None:
        cfg = ck["config"]
        rates = {"weights": cfg["lr"], "prior": cfg["lr"], "posteriors": cfg["lr_posterior"],
                 "encoder": cfg["lr_encoder"]}
        unnamed = [i for i, g in enumerate(opt["param_groups"]) if g.get("name") not in rates and "base_lr" not in g]
        if unnamed:
            raise UnmigratableRunError(
                f"{source}: cannot be upgraded: optimizer parameter group(s) {unnamed} have no name (weights, "
                "encoder, prior, posteriors) to restore their learning rate from; load the weights alone "
                "(drop the checkpoint's 'optimizer') or retrain the run"
            )
        groups = [{"base_lr": rates[g["name"]], **g} if "base_lr" not in g else g for g in opt["param_groups"]]
        ck["optimizer"] = {**opt, "param_groups": groups}
    return ck


#: ``version -> (field, value)``: the field each later step adds, with the value that reproduces
#: every run saved before it (the behaviour it had; the versions 3-9 and 11-13 of the module docstring).
ADDED_FIELD: dict[int, tuple[str, Any]] = {
    2: ("periphery_factor", 1), 3: ("vision_colour_after_epochs", 0), 4: ("layout_pretrain_permute", False),
    5: ("max_zoom", 1.0), 6: ("attention_place", "tanh"), 7: ("central_weight", 0.0),
    8: ("vision_change_weight", 0.0), 10: ("attention_restart_epoch", 0),
    11: ("hue_jitter_deg", 0.0), 12: ("role_inference", False)}


def _v9_to_v10_config(d: dict[str, Any], source: str) -> dict[str, Any]:
    """Add ``central_moves_window``: True for a run trained with the central term (its target
    glimpse moved the window then), False (no effect) without it."""
    return {"central_moves_window": float(d.get("central_weight", 0.0)) > 0, **d}


def _adds_field(version: int) -> Callable[[dict[str, Any], str], dict[str, Any]]:
    """The config step ``version -> version + 1``: :data:`ADDED_FIELD`'s field with its value."""
    field, value = ADDED_FIELD[version]
    return lambda d, source: {field: value, **d}


def _config_in_checkpoint(step: Callable[[dict[str, Any], str], dict[str, Any]]
                          ) -> Callable[[dict[str, Any], str], dict[str, Any]]:
    """A checkpoint step that applies a config step to the checkpoint's config."""
    return lambda ck, source: {**ck, "config": step(ck["config"], source)}


#: ``version -> step`` that upgrades a stored dict of that version to the next one.
_CONFIG_STEPS: dict[int, Callable[[dict[str, Any], str], dict[str, Any]]] = {
    1: _v1_to_v2_config, **{v: _adds_field(v) for v in ADDED_FIELD}, 9: _v9_to_v10_config}
_CHECKPOINT_STEPS: dict[int, Callable[[dict[str, Any], str], dict[str, Any]]] = {
    1: _v1_to_v2_checkpoint, **{v: _config_in_checkpoint(_CONFIG_STEPS[v]) for v in (*ADDED_FIELD, 9)}}


def _check_version(version: Any, source: str) -> int:
    if not isinstance(version, int) or isinstance(version, bool) or not 1 <= version <= FORMAT_VERSION:
        newer = isinstance(version, int) and version > FORMAT_VERSION
        raise UnmigratableRunError(
            f"{source}: format version {version!r}, but this code reads versions 1 to {FORMAT_VERSION}; "
            + ("it was written by a newer version of vpc-stacking: update the code"
               if newer else "it is damaged or not written by vpc-stacking: retrain it or restore it from a copy")
        )
    return version


def upgrade_config(d: dict[str, Any], version: int, source: str | Path) -> VPCConfig:
    """The current config of a stored config dict of format ``version`` (``source`` names the
    run in errors).

    Raises:
        UnmigratableRunError: the version is unknown, or the run needs a deleted behaviour.
        ConfigError: after the upgrade, a field is unknown or invalid.
    """
    v = _check_version(version, str(source))
    for step in range(v, FORMAT_VERSION):
        d = _CONFIG_STEPS[step](d, str(source))
    return VPCConfig.from_dict(d)


def upgrade_checkpoint(ck: dict[str, Any], source: str | Path) -> dict[str, Any]:
    """A checkpoint dict (``torch.load`` of a vpc checkpoint) in the current format: its
    ``config`` a current :meth:`VPCConfig.to_dict`, ``format_version`` :data:`FORMAT_VERSION`.

    Raises:
        UnmigratableRunError: as :func:`upgrade_config`.
    """
    v = _check_version(ck.get("format_version"), str(source))
    for step in range(v, FORMAT_VERSION):
        ck = _CHECKPOINT_STEPS[step](ck, str(source))
    return {**ck, "format_version": FORMAT_VERSION, "config": VPCConfig.from_dict(ck["config"]).to_dict()}


def config_file_dict(config: VPCConfig) -> dict[str, Any]:
    """What a run's ``config.json`` holds: the config's fields and :data:`VERSION_KEY`."""
    return {**config.to_dict(), VERSION_KEY: FORMAT_VERSION}


def read_config_file(d: dict[str, Any], source: str | Path) -> VPCConfig:
    """The current config of a run's ``config.json`` contents (without :data:`VERSION_KEY`:
    version 1, the layout before the key existed)."""
    d = dict(d)
    return upgrade_config(d, d.pop(VERSION_KEY, 1), source)

