"""Reading the demonstration datasets (HDF5) and their fingerprints.

Layout (one file per split, written by ``executor``'s collector)::

    /                attrs: version, split, seed, grid_n, T, dt, image_size, joint_names (8),
                            joint_ranges (8, 2), combos, ...
    /episodes/<i>/   images uint8 (T, S, S, 3), joints float32 (T, 8), blocks float32 (T, 3, 7)
                     attrs: goal (e.g. "GBR"), cells int (3, 2), success bool

Episodes are the subgroups of ``/episodes`` named by their decimal index, in numeric order.

Fingerprint. Two levels, both stored in every checkpoint:

- ``format``: the fields a model depends on, ``T, image_size, joint_names, joint_ranges``.
  Any dataset a model is used with (train, test, a planning episode) must match it.
- ``episodes``: the format plus ``split``, the number of episodes, their names, a SHA-256 of
  all joint trajectories and their moments ``joints_moments`` (per joint: mean, standard
  deviation and mean absolute step, over all episodes and steps). The free per-sequence
  posteriors are tied to it: ``--resume`` needs the same training set.

Two collections of the same episodes on different machines or library builds can differ in
the last bits of a float32 joint angle (the expert's IK runs in float64 through BLAS kernels
chosen per CPU), which changes the SHA-256 but not the demonstrations. So two fingerprints
whose moments agree within ``JOINTS_ATOL`` (1e-6 rad: a float32 step near pi is 2.4e-7) are
the same episodes even where the hashes differ; a real change of one episode in N moves a
moment by about its change / N, far above that tolerance.

Each level has a short SHA-256 ``digest`` of its canonical JSON; the field values are stored
too, so a refusal can name the fields that differ.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import torch
from torch import Tensor

from .errors import DatasetError, first_line

REQUIRED_ROOT_ATTRS = ("version", "T", "image_size", "joint_names", "joint_ranges")
FORMAT_FIELDS = ("T", "image_size", "joint_names", "joint_ranges")
JOINTS_ATOL = 1e-6  # rad (m for the gripper): float noise between two collections, not a change
#: The layout versions (root attribute ``version``) this reader knows: the collector's
#: ``executor.sim.collect.DATASET_VERSION``. A file of another version may store other fields under
#: the same names, so it is refused rather than read as this layout.
DATASET_VERSIONS = (1,)
#: How far (a fraction of each joint's range width) a stored joint value may lie outside the
#: file's own ``joint_ranges``: the simulated gripper overshoots its 0.08 m limit by a few
#: hundredths of a millimetre, while a value far outside is a corrupt or foreign file whose
#: motor encoding (fitted to the data's range) would be meaningless.
JOINT_RANGE_SLACK = 0.01


@dataclass(frozen=True)
class Fingerprint:
    """What a model needs to know about the data it was trained on (see the module docstring)."""

    fields: dict[str, Any]

    @property
    def format(self) -> dict[str, Any]:
        return {k: self.fields[k] for k in FORMAT_FIELDS}

    @property
    def format_digest(self) -> str:
        return _digest(self.format)

    @property
    def digest(self) -> str:
        return _digest(self.fields)

    def to_dict(self) -> dict[str, Any]:
        return {"fields": self.fields, "format_digest": self.format_digest, "digest": self.digest}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Fingerprint:
        return cls(dict(d["fields"]))

    def diff(self, other: Fingerprint, level: str = "format") -> list[str]:
        """``"field: mine vs theirs"`` for every differing field of ``level`` ('format' or 'episodes').

        At the 'episodes' level the joint trajectories are one item (:func:`joints_differ`).
        """
        joints = ("joints_sha256", "joints_moments")
        keys = FORMAT_FIELDS if level == "format" else tuple(
            k for k in dict.fromkeys((*self.fields, *other.fields)) if k not in joints)
        out = [f"{k}: {_short(self.fields.get(k))} vs {_short(other.fields.get(k))}"
               for k in keys if self.fields.get(k) != other.fields.get(k)]
        change = joints_differ(self.fields, other.fields) if level == "episodes" else None
        return out + ([change] if change else [])

    def same_episodes(self, other: Fingerprint) -> bool:
        """The same training episodes (float noise in the joints aside)."""
        return not self.diff(other, "episodes")


def joints_differ(a: dict[str, Any], b: dict[str, Any]) -> str | None:
    """How the joint trajectories of two fingerprints' fields differ, or None where they are the
    same episodes: equal hashes, or moments on both sides that agree within :data:`JOINTS_ATOL`
    (float noise of another collection). Without moments on a side, only the hash can tell."""
    ha, hb = a.get("joints_sha256"), b.get("joints_sha256")
    ma, mb = a.get("joints_moments"), b.get("joints_moments")
    if ha == hb:
        return None
    if ma is None or mb is None:
        return f"joints_sha256: {_short(ha)} vs {_short(hb)} (no joint moments on one side to tell float noise from a change)"
    d = np.abs(np.subtract(ma, mb)).max() if len(ma) == len(mb) else float("inf")
    return None if d <= JOINTS_ATOL else f"joints_moments: differ by up to {d:.2g} (more than {JOINTS_ATOL:g})"


def _short(v: Any) -> str:
    s = json.dumps(v)
    return s if len(s) <= 60 else s[:57] + "..."


def _digest(obj: Any) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True).encode()).hexdigest()[:16]


@dataclass
class EpisodeSet:
    """All episodes of one dataset file, in memory.

    Attributes:
        images: uint8 ``(N, T, S, S, 3)``.
        joints: float32 ``(N, T, 8)``.
        goals: goal combo per episode (e.g. ``"GBR"``).
        names: episode group names (``"0", "1", ...``).
        attrs: the root attributes (JSON-friendly).
        fingerprint: see the module docstring.
        success: the expert's success flag per episode.
        blocks0: float32 ``(N, 3, 3)``, the R, G, B cube centres (m) at t = 0, or ``(0, 3, 3)``
            when the file stores no ``blocks`` (the auxiliary layout loss and the probe's
            grasp errors need them).
    """

    images: np.ndarray
    joints: np.ndarray
    goals: list[str]
    names: list[str]
    attrs: dict[str, Any]
    fingerprint: Fingerprint
    path: Path | None = None
    success: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))
    blocks0: np.ndarray = field(default_factory=lambda: np.zeros((0, 3, 3), np.float32))

    def __len__(self) -> int:
        return self.images.shape[0]

    @property
    def T(self) -> int:
        return self.images.shape[1]

    @property
    def image_size(self) -> int:
        return self.images.shape[2]


def _plain(v: Any) -> Any:
    """h5py attribute values -> JSON-friendly Python values."""
    if isinstance(v, bytes):
        return v.decode()
    if isinstance(v, np.ndarray):
        if v.dtype.kind in "SO":
            return [_plain(x) for x in v.tolist()]
        return v.tolist()
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    return v


@contextlib.contextmanager
def _readable(path: Path, where: str) -> Iterator[None]:
    """Turn a low-level read error (h5py raises OSError, RuntimeError, KeyError, ... depending on
    where a file is damaged) into one :class:`DatasetError` naming the file and ``where``."""
    try:
        yield
    except DatasetError:
        raise
    except (OSError, RuntimeError, KeyError, ValueError, TypeError, IndexError) as e:
        raise DatasetError(f"dataset {path}: {where} cannot be read, the file is damaged ({first_line(e)}); "
                           "re-collect it (vpc-stack collect)") from e


def read_dataset(path: str | Path, expect_image_size: int | None = None, images: bool = True) -> EpisodeSet:
    """Read and validate a dataset file.

    With ``images=False`` the frames are validated but not read (``EpisodeSet.images`` is then
    all zeros): enough for the fingerprint, at a fraction of the time.

    Raises:
        DatasetError: the file is missing, a directory or unreadable, its layout ``version`` is
            not one of :data:`DATASET_VERSIONS`, a required attribute or dataset is missing,
            shapes disagree with the root attributes, joints or block poses are not finite, or
            joints lie outside the file's ``joint_ranges`` (:data:`JOINT_RANGE_SLACK`); each
            names the file, and the episodes where it is theirs.
    """
    path = Path(path)
    f = _open(path)
    with f, _readable(path, "its root"):
        attrs = _root_attrs(f, path, expect_image_size)
        T, S = int(attrs["T"]), int(attrs["image_size"])
        names_j = [str(x) for x in attrs["joint_names"]]
        ranges = np.asarray(attrs["joint_ranges"], dtype=np.float64)
        names = _episode_names(f, path)
        eps = _read_episodes(path, f["episodes"], names, T, S, len(names_j), images)
    _check_values(path, names, eps.joints, ranges, names_j, eps.finite_blocks)
    fp = Fingerprint(
        {
            "T": T,
            "image_size": S,
            "joint_names": names_j,
            "joint_ranges": np.round(ranges, 9).tolist(),
            "split": str(attrs.get("split", "")),
            "n_episodes": len(names),
            "episode_names": _digest(names),
            "joints_sha256": hashlib.sha256(eps.joints.tobytes()).hexdigest()[:16],
            "joints_moments": joints_moments(eps.joints),
        }
    )
    return EpisodeSet(eps.frames, eps.joints, eps.goals, names, attrs, fp, path, eps.success, eps.blocks0)


def _open(path: Path) -> h5py.File:
    """The dataset file, open for reading; a missing file, a directory or a non-HDF5 file is a
    :class:`DatasetError` that says what to do."""
    if path.is_dir():
        inside = ", ".join(p.name for p in sorted(path.glob("*.h5"))[:3])
        raise DatasetError(f"dataset {path} is a directory; a dataset is one .h5 file written by vpc-stack collect"
                           + (f" (this directory holds {inside})" if inside else ""))
    if not path.is_file():
        raise DatasetError(f"dataset {path} does not exist; collect it first (vpc-stack collect)")
    try:
        return h5py.File(path, "r")
    except OSError as e:
        raise DatasetError(f"dataset {path} is not a readable HDF5 file ({e}); re-collect it") from e


def _root_attrs(f: h5py.File, path: Path, expect_image_size: int | None) -> dict[str, Any]:
    """The root attributes (JSON-friendly), checked: the required ones, the layout version,
    the joint ranges' shape and the image size the caller expects."""
    attrs = {k: _plain(v) for k, v in f.attrs.items()}
    missing = [k for k in REQUIRED_ROOT_ATTRS if k not in attrs]
    if missing:
        raise DatasetError(f"dataset {path} lacks root attribute(s) {', '.join(missing)}; re-collect it")
    if attrs["version"] not in DATASET_VERSIONS:
        raise DatasetError(
            f"dataset {path} has layout version {_short(attrs['version'])}, but this code reads version "
            f"{', '.join(map(str, DATASET_VERSIONS))}; re-collect it with this code (vpc-stack collect)"
        )
    n_joints = len(attrs["joint_names"])
    ranges = np.asarray(attrs["joint_ranges"], dtype=np.float64)
    if ranges.shape != (n_joints, 2):
        raise DatasetError(f"dataset {path}: joint_ranges has shape {ranges.shape}, expected ({n_joints}, 2)")
    S = int(attrs["image_size"])
    if expect_image_size is not None and S != expect_image_size:
        raise DatasetError(
            f"dataset {path} has image_size {S}, but the model needs {expect_image_size}x{expect_image_size} frames"
        )
    return attrs


def _episode_names(f: h5py.File, path: Path) -> list[str]:
    """The subgroups of ``/episodes``, in numeric order (at least one)."""
    if "episodes" not in f or not isinstance(f["episodes"], h5py.Group):
        raise DatasetError(f"dataset {path} has no /episodes group")
    try:
        names = sorted(f["episodes"].keys(), key=int)
    except ValueError as e:
        raise DatasetError(f"dataset {path}: episode names must be decimal indices ({e})") from e
    if not names:
        raise DatasetError(f"dataset {path} has no episodes")
    return names


@dataclass
class _Episodes:
    """The per-episode arrays of a dataset, as :func:`read_dataset` reads them."""

    frames: np.ndarray
    joints: np.ndarray
    goals: list[str]
    success: np.ndarray
    blocks0: np.ndarray
    finite_blocks: np.ndarray


def _read_episodes(path: Path, group: h5py.Group, names: list[str], T: int, S: int, J: int,
                   images: bool) -> _Episodes:
    """Every episode's arrays, their shapes checked against the root's ``T``, ``image_size``
    and joint count; the frames only where ``images``; the blocks only if every episode has them."""
    N = len(names)
    has_blocks = True
    for name in names:
        with _readable(path, f"episode {name}"):
            has_blocks = has_blocks and "blocks" in group[name]
    out = _Episodes(np.zeros((N, T, S, S, 3), np.uint8), np.empty((N, T, J), np.float32), [], np.zeros(N, bool),
                    np.zeros((N if has_blocks else 0, 3, 3), np.float32), np.ones(N, bool))
    for i, name in enumerate(names):
        with _readable(path, f"episode {name}"):
            ep = group[name]
            _check_episode(path, name, ep, T, S, J)
            if images:
                out.frames[i] = ep["images"][()]
            out.joints[i] = ep["joints"][()]
            if has_blocks:
                b = ep["blocks"]
                if b.ndim != 3 or b.shape[1:] != (3, 7):
                    raise DatasetError(f"dataset {path}: episode {name} blocks have shape {b.shape}, expected (T, 3, 7)")
                poses = b[()]
                out.finite_blocks[i] = np.isfinite(poses).all()
                out.blocks0[i] = poses[0, :, :3]
            out.goals.append(str(_plain(ep.attrs.get("goal", ""))))
            out.success[i] = bool(ep.attrs.get("success", True))
    return out


def _check_episode(path: Path, name: str, ep: h5py.Group, T: int, S: int, J: int) -> None:
    """An episode has ``images`` uint8 ``(T, S, S, 3)`` and ``joints`` ``(T, J)``."""
    for key in ("images", "joints"):
        if key not in ep:
            raise DatasetError(f"dataset {path}: episode {name} lacks '{key}'")
    if ep["images"].shape != (T, S, S, 3) or ep["images"].dtype != np.uint8:
        raise DatasetError(
            f"dataset {path}: episode {name} images are {ep['images'].dtype} {ep['images'].shape}, "
            f"expected uint8 {(T, S, S, 3)} (root T={T}, image_size={S})"
        )
    if ep["joints"].shape != (T, J):
        raise DatasetError(f"dataset {path}: episode {name} joints have shape {ep['joints'].shape}, expected {(T, J)}")


def _check_values(path: Path, names: list[str], joints: np.ndarray, ranges: np.ndarray, joint_names: list[str],
                  finite_blocks: np.ndarray) -> None:
    """Refuse non-finite joints or block poses, and joints outside the file's own
    ``joint_ranges`` (by more than :data:`JOINT_RANGE_SLACK`), naming the episodes and the field."""
    def episodes(bad: np.ndarray) -> str:
        idx = np.nonzero(bad)[0]
        return ", ".join(names[i] for i in idx[:5]) + (f" (and {len(idx) - 5} more)" if len(idx) > 5 else "")

    finite = np.isfinite(joints).all((1, 2))
    if not finite.all():
        raise DatasetError(f"dataset {path}: non-finite 'joints' values in episode(s) {episodes(~finite)}; "
                           "re-collect it")
    if not finite_blocks.all():
        raise DatasetError(f"dataset {path}: non-finite 'blocks' values (block poses) in episode(s) "
                           f"{episodes(~finite_blocks)}; re-collect it")
    slack = JOINT_RANGE_SLACK * (ranges[:, 1] - ranges[:, 0])
    outside = (joints < ranges[:, 0] - slack) | (joints > ranges[:, 1] + slack)  # (N, T, J)
    if outside.any():
        i, t, j = (int(x[0]) for x in np.nonzero(outside))
        raise DatasetError(
            f"dataset {path}: 'joints' outside the file's joint_ranges in episode(s) {episodes(outside.any((1, 2)))} "
            f"(episode {names[i]}, step {t}: {joint_names[j]} = {joints[i, t, j]:.4g}, range "
            f"[{ranges[j, 0]:.4g}, {ranges[j, 1]:.4g}]); re-collect it"
        )


def joints_moments(joints: np.ndarray) -> list[float]:
    r"""Per joint j, over episodes i and steps t: :math:`\bar q_j`, :math:`\sigma_j` and
    :math:`\overline{|q_{i,t+1,j} - q_{i,t,j}|}`, concatenated (3 J floats, in float64)."""
    q = np.asarray(joints, np.float64).reshape(-1, joints.shape[-2], joints.shape[-1])
    steps = np.abs(np.diff(q, axis=1)).mean((0, 1)) if q.shape[1] > 1 else np.zeros(q.shape[-1])
    return [float(v) for v in np.concatenate([q.mean((0, 1)), q.std((0, 1)), steps])]


def dataset_split(path: str | Path) -> str:
    """The ``split`` root attribute of a dataset file, cheaply ("" when it cannot be read: the
    full read reports why)."""
    try:
        with h5py.File(path, "r") as f:
            return str(_plain(f.attrs.get("split", "")))
    except Exception:  # noqa: BLE001 - read_dataset gives the one-line error
        return ""


def not_held_out(trained_on: Fingerprint, data: Fingerprint) -> str | None:
    """Why ``data`` is no held-out test of a model trained on ``trained_on`` (None when it is)."""
    if trained_on.same_episodes(data):
        return "it is the run's own training data"
    split = data.fields.get("split")
    if split and split != "test" and split == trained_on.fields.get("split"):
        return f"it is a {split} split, like the run's training data, not the test split"
    return None


def frames_to_tensor(images: np.ndarray | Tensor) -> Tensor:
    """uint8 ``(..., H, W, 3)`` -> float ``(..., 3, H, W)`` in [-1, 1]."""
    x = torch.as_tensor(images)
    return x.movedim(-1, -3).float().div(127.5).sub(1.0)


def tensor_to_frames(x: Tensor) -> np.ndarray:
    """float ``(..., 3, H, W)`` in [-1, 1] -> uint8 ``(..., H, W, 3)``."""
    y = ((x.detach().float().clamp(-1, 1) + 1) * 127.5).round().to(torch.uint8)
    return y.movedim(-3, -1).cpu().numpy()
