"""Dataset collection: run the scripted expert on sampled scenes and write the HDF5 split.

Layout (read by :mod:`vpc.data`):
  root attrs  version, split, seed, grid_n, T, dt, image_size, joint_names, joint_ranges,
              combos, camera (JSON), control_dt, failed_attempts, code_fingerprint,
              goals_per_scene
  episodes/<i>/images uint8 (T, 64, 64, 3), joints float32 (T, 8), blocks float32 (T, 3, 7)
  episodes/<i> attrs  goal, cells (3, 2), success, attempt, seed

Determinism: with ``goals_per_scene`` K (default 1), episode ``i`` shows scene ``s = i // K``
with goal ``combos[(s + i % K) % len(combos)]``, and on attempt ``a`` its scene comes from
``numpy.random.default_rng([seed, s, a])``. K = 1 is one goal per scene (episode i: scene i,
goal ``combos[i % len(combos)]``). K > 1 shows each scene with K different goals, so the goal
order is the only thing that tells those episodes apart: a network cannot paint a scene's tower
from memory of the scene. The K episodes of a scene share it as long as the expert succeeds on
the first attempt (a resampled episode gets a scene of its own; ``attempt`` says which), and
with K = 2 the even episodes are the K = 1 file's episodes 0, 1, 2, ... Workers give the same
file as a serial run. Failed expert attempts are resampled and counted.

Atomicity (:func:`vpc.files.atomic_write`): each finished episode is written as
``<out>.parts/<i>.npz``; the HDF5 file is assembled into ``<out>.<pid>.tmp`` and renamed onto
``<out>`` at the end. An interrupted run leaves only the parts directory, which
``resume=True`` continues from. One collection per output at a time: ``<out>.lock`` is held
with ``fcntl.flock`` while it runs.
"""

from __future__ import annotations

import hashlib
import json
import multiprocessing as mp
import os
import shutil
import time
from pathlib import Path

import h5py
import numpy as np
from tqdm import tqdm

from executor.errors import CollectError
from executor.sim.expert import Expert, stored_dt
from robots import panda
from robots.scene import (CAMERA_FOVY, CAMERA_POS, CAMERA_TARGET, COMBOS, CONTROL_DT, GRID_N,
                          IMAGE_SIZE, Scene, check_split)
from vpc.errors import VPCError, first_line
from vpc.files import (NAME_MAX, LockedError, atomic_write, check_name, exclusive_lock,
                       is_disk_full, probe_writable)

DATASET_VERSION = 1
MAX_ATTEMPTS = 20


def code_fingerprint() -> str:
    """Hash of the sources that determine the data (scene, env, expert, IK)."""
    h = hashlib.sha256()
    root = Path(__file__).resolve().parents[2]
    for rel in ("robots/scene.py", "robots/panda.py", "executor/sim/env.py", "executor/sim/expert.py",
                "kinematics/ik.py"):
        h.update((root / rel).read_bytes())
    return h.hexdigest()[:16]


def episode_seed_scene(split: str, seed: int, index: int, attempt: int) -> Scene:
    return Scene.sample(split, np.random.default_rng([seed, index, attempt]))


def episode_scene_goal(split: str, seed: int, index: int, attempt: int,
                       goals_per_scene: int = 1) -> tuple[Scene, str]:
    """Episode ``index``'s scene on ``attempt`` and its goal (module docstring, Determinism)."""
    combos = COMBOS[split]
    scene = index // goals_per_scene
    return (episode_seed_scene(split, seed, scene, attempt),
            combos[(scene + index % goals_per_scene) % len(combos)])


def _write_part(path: Path, **arrays) -> None:
    """One episode's part file, written atomically (a killed worker leaves no half file)."""

    def write(tmp: Path) -> None:
        with open(tmp, "wb") as f:  # a file object: np.savez would append .npz to a path
            np.savez(f, **arrays)

    atomic_write(path, write)


_EXPERT = None


def _collect_one(job: tuple) -> dict:
    """Worker: one episode (with resampling on failure), written to its part file."""
    global _EXPERT
    split, seed, index, T, parts_dir, goals_per_scene = job

    if _EXPERT is None:
        _EXPERT = Expert()
    failures = []
    for attempt in range(MAX_ATTEMPTS):
        scene, goal = episode_scene_goal(split, seed, index, attempt, goals_per_scene)
        demo = _EXPERT.run(scene, goal, T=T)
        if demo.outcome.success:
            ep = demo.downsample(T)
            _write_part(Path(parts_dir) / f"{index}.npz", **ep, goal=goal, cells=scene.cells,
                        attempt=attempt, failures=json.dumps(failures))
            return {"index": index, "attempt": attempt, "failures": failures}
        failures.append(demo.outcome.reason)
    raise CollectError(f"episode {index}: the expert failed {MAX_ATTEMPTS} times ({failures[-3:]}); "
                       "collect with another --seed")


def root_attrs(split: str, seed: int, T: int, goals_per_scene: int = 1) -> dict:
    return {
        "version": DATASET_VERSION, "split": split, "seed": int(seed), "grid_n": GRID_N[split],
        "T": int(T), "dt": float(stored_dt(T)), "image_size": IMAGE_SIZE,
        "joint_names": list(panda.JOINT_NAMES), "joint_ranges": np.asarray(panda.joint_ranges()),
        "combos": list(COMBOS[split]), "control_dt": CONTROL_DT,
        "camera": json.dumps({"pos": CAMERA_POS.tolist(), "target": CAMERA_TARGET.tolist(),
                              "fovy": CAMERA_FOVY, "name": "front"}),
        "code_fingerprint": code_fingerprint(), "goals_per_scene": int(goals_per_scene),
    }


# Settings that files and parts collected before they existed hold implicitly.
_SETTING_DEFAULTS = {"goals_per_scene": 1}


def _setting(stored, key: str):
    """``key``'s value in a manifest or a file's attrs, its default where they predate it (a
    numpy scalar as a plain one: 2, not np.int64(2))."""
    v = stored.get(key, _SETTING_DEFAULTS.get(key))
    return v.item() if isinstance(v, np.generic) else v


def check_target(out: Path) -> None:
    """``out`` must be a file path whose nearest existing ancestor is a directory in which a
    file can be created (:func:`vpc.files.probe_writable`; missing directories are created when
    the collection starts, as the README's ``--out data/train.h5`` in a fresh clone needs), its
    name and those of ``<out>.parts``/``<out>.lock`` within the system's limit (checked before
    any work)."""

    try:
        check_name(out, "--out")
    except VPCError as e:
        raise CollectError(str(e)) from None
    n, most = len(out.name.encode()), NAME_MAX - len(parts_dir(out).name) + len(out.name)
    if n > most:
        raise CollectError(f"--out {str(out)[:60]}...: its name is {n} bytes long; with the .parts suffix "
                           f"collect adds it is over the system's limit of {NAME_MAX}; choose a name of "
                           f"at most {most} bytes")
    if out.is_dir():
        raise CollectError(f"--out {out} is a directory; give a file path such as {out / 'train.h5'}")
    parent = out.parent if str(out.parent) else Path(".")
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    if not parent.is_dir():
        raise CollectError(f"cannot write {out}: {parent} is not a directory; choose another --out")
    try:
        probe_writable(parent, "--out", out)
    except VPCError as e:
        raise CollectError(str(e)) from None


def check_output(out: Path, resume: bool, overwrite: bool) -> None:
    if resume and overwrite:
        raise CollectError("--resume and --overwrite exclude each other: pick one")
    check_target(out)
    parts = parts_dir(out)
    if out.exists() and not (resume or overwrite):
        raise CollectError(f"{out} exists: pass --resume to extend it or --overwrite to replace it")
    if parts.exists() and not (resume or overwrite):
        raise CollectError(f"{parts} holds an interrupted collection: pass --resume to continue "
                           "it or --overwrite to start again")


def parts_dir(out: Path) -> Path:
    return Path(str(out) + ".parts")


def _part_indices(parts: Path) -> set[int]:
    """Indices of the finished part files (``<i>.npz``; a worker's ``<i>.npz.<pid>.tmp`` does
    not count)."""
    if not parts.is_dir():
        return set()
    stems = (p.name.split(".")[0] for p in parts.glob("*.npz"))
    return {int(stem) for stem in stems if stem.isdigit()}


def _check_parts(parts: Path, manifest: dict, episodes: int) -> None:
    """Refuse to resume parts collected with other settings, or more parts than ``episodes``.

    A manifest without any part (left by a refused or killed start) commits nothing: it is
    replaced, not obeyed.
    """
    mpath = parts / "manifest.json"
    stored = _part_indices(parts)
    if mpath.exists() and stored:
        try:
            old = json.loads(mpath.read_text())
        except (OSError, ValueError) as e:
            raise CollectError(f"cannot resume {parts}: its manifest.json is unreadable ({e}); "
                               "pass --overwrite to start again") from e
        diff = {k: _setting(old, k) for k, v in manifest.items() if _setting(old, k) != v}
        if diff:
            raise CollectError(f"cannot resume {parts}: its episodes were collected with {diff}; "
                               "resume with those settings, or pass --overwrite to discard them")
    beyond = sorted(i for i in stored if i >= episodes)
    if beyond:
        raise CollectError(f"cannot resume {parts} with --episodes {episodes}: it holds episode(s) up "
                           f"to {beyond[-1]}; pass --episodes {beyond[-1] + 1} or more")


def _check_finished(out: Path, manifest: dict, episodes: int) -> int:
    """The number of episodes of a finished ``out`` that ``--resume`` extends, after checking
    that it is readable, of the same settings and not longer than ``episodes``."""

    try:
        with h5py.File(out, "r") as f:
            for k, v in manifest.items():
                had = _setting(f.attrs, k)
                if k != "code_fingerprint" and had != v:
                    flag = k.replace("_", "-")
                    raise CollectError(f"cannot resume {out}: its {k} is {had!r}, not {v!r}; "
                                       f"resume with --{flag} {had} or choose another --out")
            n = len(f["episodes"])
    except CollectError:
        raise
    except (OSError, KeyError, RuntimeError, ValueError) as e:
        raise CollectError(f"cannot resume {out}: it is not a readable dataset ({first_line(e)}); "
                           "move it away, or pass --overwrite to replace it") from e
    if n > episodes:
        raise CollectError(f"cannot resume {out} with --episodes {episodes}: it holds {n} episodes; "
                           f"pass --episodes {n} or more (--episodes is the total)")
    return n


def _finished_to_parts(out: Path, parts: Path) -> None:
    """The episodes of a finished ``out`` become part files (extending it with ``--resume``)."""

    with h5py.File(out, "r") as f:
        for key, g in f["episodes"].items():
            p = parts / f"{int(key)}.npz"
            if p.exists():
                continue
            try:
                ep = {"images": g["images"][()], "joints": g["joints"][()], "blocks": g["blocks"][()],
                      "goal": g.attrs["goal"], "cells": g.attrs["cells"],
                      "attempt": g.attrs.get("attempt", 0)}
            except (OSError, KeyError, RuntimeError, ValueError) as e:
                raise CollectError(f"cannot resume {out}: episode {key} is unreadable "
                                   f"({first_line(e)}); pass --overwrite to collect it again") from e
            _write_part(p, **ep, failures="[]")


def _assemble(parts: Path, out: Path, attrs: dict, episodes: int) -> int:
    """Write the part files 0..episodes-1 into ``out`` atomically; the expert's failed attempts."""

    n_fail = [0]

    def write(tmp: Path) -> None:
        with h5py.File(tmp, "w") as f:
            for k, v in attrs.items():
                f.attrs[k] = v
            eps = f.create_group("episodes")
            for i in range(episodes):
                with np.load(parts / f"{i}.npz") as z:
                    g = eps.create_group(str(i))
                    g.create_dataset("images", data=z["images"], compression="gzip", compression_opts=1)
                    g.create_dataset("joints", data=z["joints"])
                    g.create_dataset("blocks", data=z["blocks"])
                    g.attrs["goal"] = str(z["goal"])
                    g.attrs["cells"] = z["cells"]
                    g.attrs["success"] = True
                    g.attrs["attempt"] = int(z["attempt"])
                    n_fail[0] += int(z["attempt"])
            f.attrs["failed_attempts"] = n_fail[0]
            f.attrs["episodes"] = episodes

    atomic_write(out, write)
    return n_fail[0]


def collect(split: str, episodes: int, seed: int, out: str | Path, *, T: int = 50,
            workers: int | None = None, resume: bool = False, overwrite: bool = False,
            progress: bool = True, goals_per_scene: int = 1) -> dict:
    """Collect ``episodes`` successful expert demonstrations into ``out`` (HDF5). Returns stats.

    Everything is checked before any work; a refused call leaves the files as they were.
    One collection at a time per ``out``: it holds an ``fcntl.flock`` lock on ``<out>.lock``
    (released by the kernel when the process dies, so a killed run never leaves a stale lock);
    a second one is refused with :class:`CollectError`.
    """

    check_split(split)
    n_combos = len(COMBOS[split])
    if isinstance(goals_per_scene, bool) or not isinstance(goals_per_scene, (int, np.integer)) \
            or not 1 <= goals_per_scene <= n_combos:
        raise CollectError(f"--goals-per-scene must be an integer from 1 to {n_combos} (the {split} split's "
                           f"goal orders), not {goals_per_scene!r}")
    if int(episodes) < 1:
        raise CollectError(f"--episodes must be at least 1, got {episodes}")
    if int(T) < 10:
        raise CollectError(f"T must be at least 10 stored steps, got {T}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise CollectError(f"--seed must be an integer >= 0 (it seeds numpy's generator), not {seed!r}")
    out = Path(out)
    check_output(out, resume, overwrite)
    out.parent.mkdir(parents=True, exist_ok=True)
    try:
        with exclusive_lock(Path(str(out) + ".lock"),
                            f"{out} is being written by another collect; wait for it or choose another --out"):
            try:
                return _collect_locked(split, int(episodes), int(seed), out, int(T), workers, resume,
                                       overwrite, progress, int(goals_per_scene))
            except Exception as e:
                if not is_disk_full(e):
                    raise
                raise CollectError(_disk_full_note(out)) from e
    except LockedError as e:
        raise CollectError(str(e)) from None


def _disk_full_note(out: Path) -> str:
    """What a collect that ran out of disk space (or hit the file-size limit) kept: its finished
    episodes as parts for ``--resume`` (a parts directory without any is removed)."""
    parts = parts_dir(out)
    kept = len(_part_indices(parts))
    if not kept:
        shutil.rmtree(parts, ignore_errors=True)
    what = (f"kept: the {kept} finished episode(s) in {parts}" if kept else "no episode had finished")
    if out.exists():
        what += f", and {out} as it was"
    again = "run it again with --resume to continue" if kept else "run it again"
    return (f"cannot write {out}: the disk is full or the file-size limit (ulimit -f) was hit; {what}; "
            f"free some space and {again}")


def _collect_locked(split: str, episodes: int, seed: int, out: Path, T: int, workers: int | None,
                    resume: bool, overwrite: bool, progress: bool, goals_per_scene: int) -> dict:

    check_output(out, resume, overwrite)  # again: another collect may have finished meanwhile
    parts = parts_dir(out)
    attrs = root_attrs(split, seed, T, goals_per_scene)
    manifest = {k: attrs[k] for k in ("split", "seed", "T", "code_fingerprint", "goals_per_scene")}
    if resume:  # read-only checks first: a refused resume writes nothing
        _check_parts(parts, manifest, episodes)
        if out.exists():
            _check_finished(out, manifest, episodes)
    if overwrite:
        shutil.rmtree(parts, ignore_errors=True)
    created = not parts.exists()
    try:
        parts.mkdir(exist_ok=True)
        (parts / "manifest.json").write_text(json.dumps(manifest))
        if resume and out.exists():  # extend a finished file: its episodes become parts
            _finished_to_parts(out, parts)
    except BaseException:
        if created:
            shutil.rmtree(parts, ignore_errors=True)
        raise
    done = _part_indices(parts)
    todo = [i for i in range(episodes) if i not in done]
    if workers is None:  # all cores, but a few episodes are not worth the process start-up
        workers = (os.cpu_count() or 1) if len(todo) >= 8 else 1
    workers = max(1, min(int(workers), max(len(todo), 1)))
    jobs = [(split, int(seed), i, int(T), str(parts), goals_per_scene) for i in todo]
    failures: list[str] = []
    t0 = time.time()
    bar = tqdm(total=int(episodes), initial=int(episodes) - len(todo), disable=not progress,
               desc=f"collect {split}", unit="ep")
    finished = [0]

    def _account(r):
        failures.extend(r["failures"])
        finished[0] += 1
        bar.update(1)
        bar.set_postfix(ep_per_min=f"{60 * finished[0] / max(time.time() - t0, 1e-9):.0f}",
                        failed=len(failures))
    if workers == 1:
        for j in jobs:
            _account(_collect_one(j))
    else:
        with mp.get_context("spawn").Pool(workers) as pool:
            for r in pool.imap_unordered(_collect_one, jobs):
                _account(r)
    bar.close()
    wall = time.time() - t0
    n_fail_total = _assemble(parts, out, attrs, episodes)
    shutil.rmtree(parts, ignore_errors=True)
    stats = {"episodes": episodes, "collected_now": len(todo), "wall_s": wall,
             "episodes_per_min": 60 * len(todo) / wall if todo else None,
             "failed_attempts": n_fail_total, "failure_reasons": failures, "out": str(out)}
    return stats
