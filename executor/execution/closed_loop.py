"""Closed-loop correction while a grounded plan executes (beyond open-loop tracking).

Grounding (:mod:`executor.execution.contact`) places the contacts from the first camera frame. During
execution things drift: a block may have been nudged, and a carried cube slides along the
finger pads while it is lifted (up to ~2 cm, in the expert's demonstrations too). So, as the
trajectory is tracked (:func:`executor.sim.track.track` with ``events``):

* **before each grasp descent** the target block is re-localised in the current camera frame
  (the table plane through its centre); if it moved (more than ``MIN_CORRECTION``, less than
  ``MAX_CORRECTION``, and enough of it is seen) the rest of the segment is shifted by that
  much;
* **before each release lowering** the carried cube is localised in the hand (along the
  pads' free axis and in height) and the lowering, release and retreat are shifted so that
  the cube, not the TCP, lands on the support; the support (re-localised at the grasp descent
  before, while the hand is away from it) moves them too;
* **on arrival above the support** (the pre-release hold) the cube in the hand is looked at
  once more, against the support's (re-localised) position, and what is left along the free
  axis is corrected before the gripper opens (the cube still slides while it is lowered);
* **after each release** (the end of its retreat) the partial stack is verified: is the cube
  just placed on its support, aligned and upright? The step that failed is reported.

Localisation in the closed loop is analysis by synthesis
(:class:`executor.perception.hypothesis.HypothesisRenderer`): the scene model is rendered with the robot
at its measured joints and the cube at hypothesised positions, and the one whose pixels match
the camera frame (read at ``IMAGE_SIZE`` = 128 px) best wins; occlusion by the hand and the
fingers is modelled, not guessed. A block seen with fewer than ``MIN_PIXELS`` pixels, or an
image that does not tell hypotheses apart, leaves the plan as it is (and the log says so).

A shift is applied by re-solving each control sample of the remaining segment for its TCP
moved by the correction (mink IK, posture kept), blended in over ``BLEND_IN`` s and out over
``BLEND_OUT`` s after the segment. Images only: the simulator state is read solely to judge
the partial stacks, as :func:`executor.sim.verify.verify` judges the final one.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import partial

import numpy as np

from executor.execution.contact import (RELEASE_PRE_HOLD as RELEASE_PRE_HOLD_S, Contact, Grounding,
                                        finger_yaw, in_hand_offset)
from executor.perception.hypothesis import HypothesisRenderer
from executor.perception.localise import colour_masks
from executor.sim.env import Env
from executor.sim.expert import GRASP_BELOW_CENTRE, RELEASE_GAP
from executor.sim.verify import TILT_TOL_DEG, XY_TOL, Z_TOL, tilt_deg
from kinematics.ik import TcpIK, se3
from kinematics.trajectory import JointTrajectory
from robots import panda
from robots.scene import BLOCK_NAMES, BLOCK_SIZE, CONTROL_DT

MIN_CORRECTION, MAX_CORRECTION = 0.003, 0.03  # m
BLEND_IN, BLEND_OUT = 0.3, 0.6  # s
# the closed loop reads the fixed camera at this resolution (a pixel is ~1 cm on the table at
# 64 px and ~1.7 cm along the camera's depth: too coarse to tell where a cube sits in the hand)
IMAGE_SIZE = 128
_RENDERERS: dict[int, HypothesisRenderer] = {}  # the process's hypothesis renderer, by image size
MIN_PIXELS = 8  # a block seen with fewer pixels (at IMAGE_SIZE) is not re-localised
MIN_CONTRAST = 16  # px: the best hypothesis must explain the image this much better than the worst
XY = np.eye(3)[:2]


@dataclass
class LoopLog:
    """What the closed loop measured and corrected, and the partial stacks."""

    corrections: list[dict] = field(default_factory=list)
    steps: list[dict] = field(default_factory=list)

    @property
    def failed_step(self) -> dict | None:
        return next((s for s in self.steps if not s["ok"]), None)

    def to_dict(self) -> dict:
        return {"corrections": self.corrections, "steps": self.steps}


def _shift(traj: JointTrajectory, delta: np.ndarray, k0: int, k_full: int, k_end: int,
           k_out: int, ik: TcpIK) -> JointTrajectory:
    """Move the TCP of samples k0.. by ``delta`` (3,) m: ramped in to k_full, held to k_end,
    ramped out to k_out."""
    robot = panda.pinocchio_panda()
    q = np.array(traj.q, float)
    n = len(q)
    prev = q[k0]
    for k in range(k0, min(k_out, n)):
        if k < k_full:
            w = (k - k0 + 1) / max(k_full - k0, 1)
        elif k <= k_end:
            w = 1.0
        else:
            w = 1.0 - (k - k_end) / max(k_out - k_end, 1)
        if w <= 0:
            continue
        T = robot.tcp_pose(q[k])
        qi, _ = ik.solve(se3(T[:3, 3] + w * delta, T[:3, :3]), q0=prev, dt=0.1, max_iters=20,
                         posture=q[k])
        q[k, :7] = qi[:7]
        prev = q[k]
    return traj.with_q(q)


def correction_events(grounding: Grounding, traj: JointTrajectory, first_frame: np.ndarray,
                      log: LoopLog) -> dict:
    """The ``events`` for :func:`executor.sim.track.track` that close the loop (module doc):
    control tick -> ``callback(env, trajectory, tick) -> trajectory``. Per grasp: a look before
    the descent (the cube, and the support of the place after it). Per release: a look as the
    lowering starts (the cube's slip in the hand), one just before letting go, and the check of
    the partial stack after it. ``first_frame``: the image grounding localised the blocks in.
    What each look measured and corrected goes to ``log``."""
    loop = _Loop(grounding.contacts, float(traj.times[0]), log)
    events: dict = {}
    for n, c in enumerate(grounding.contacts):
        if c.segment is None:
            continue
        if c.kind == "grasp":
            events[loop.window(c)[0]] = partial(loop.on_descent, c=c, n=n)
        else:
            grasp = next(g for g in reversed(grounding.contacts[:n]) if g.kind == "grasp")
            events[loop.window(c)[0]] = partial(loop.on_lower, c=c, grasp=grasp, n=n)
            arrival, end = loop.tick(c.time - RELEASE_PRE_HOLD_S), min(loop.window(c)[2], len(traj) - 1)
            events[arrival] = partial(loop.on_arrival, c=c, grasp=grasp, n=n)
            events[end] = partial(loop.after_release, c=c, grasp=grasp)
    return events


class _Loop:
    """The closed loop's state while one trajectory executes: the contacts, the renderers (made
    on first use), the supports' measured displacements, and the log."""

    def __init__(self, contacts: list[Contact], t0: float, log: LoopLog):
        self.contacts, self.t0, self.log = contacts, t0, log
        self.ik = TcpIK()
        self.robot = panda.pinocchio_panda()
        # release n -> its support's measured displacement
        self.support_shift: dict[int, np.ndarray] = {}

    def tick(self, t: float) -> int:
        return int(round((t - self.t0) / CONTROL_DT))

    def window(self, c: Contact) -> tuple[int, int, int, int]:
        """Ticks of a correction around contact ``c``: start, full, end of its segment, out."""
        k0, k_end = self.tick(c.segment[0]), self.tick(c.segment[1])
        return k0, k0 + int(round(BLEND_IN / CONTROL_DT)), k_end, k_end + int(round(BLEND_OUT / CONTROL_DT))

    @staticmethod
    def renderer() -> HypothesisRenderer:
        """The process's hypothesis renderer (made on first use, kept: its OpenGL context and
        scene model cost ~0.3 s to build; like :class:`Env`, one per process)."""
        if IMAGE_SIZE not in _RENDERERS:
            _RENDERERS[IMAGE_SIZE] = HypothesisRenderer(IMAGE_SIZE)
        return _RENDERERS[IMAGE_SIZE]

    @staticmethod
    def frame(env: Env) -> np.ndarray:
        """The current camera frame at ``IMAGE_SIZE`` (the model's frames are 64 x 64)."""
        return env.render(IMAGE_SIZE)

    def find(self, env: Env, img: np.ndarray, block: int, expected: np.ndarray, axes: np.ndarray,
             yaw: float, entry: dict, min_px: int | None = None,
             span: float | list[float] = MAX_CORRECTION) -> np.ndarray | None:
        """The block's centre by analysis by synthesis, or None (noted in ``entry``)."""
        seen_px = int(colour_masks(img)[block].sum())
        need = MIN_PIXELS if min_px is None else min_px
        if seen_px < need:
            entry["note"] = f"{BLOCK_NAMES[block]} hardly seen ({seen_px} px): kept"
            self.log.corrections.append(entry)
            return None
        centre, best, worst = self.renderer().search(img, block, env.joints(), expected, axes, yaw,
                                                     span=span)
        entry["pixels"], entry["mismatch_px"] = seen_px, best
        self.log.corrections.append(entry)
        if worst - best < MIN_CONTRAST:
            entry["note"] = "the image does not tell where it is: kept"
            return None
        return centre

    def relocalise_support(self, env: Env, img: np.ndarray, n: int) -> None:
        """The support of the release after grasp ``n``, seen while the hand is away from it."""
        if n + 1 >= len(self.contacts) or self.contacts[n + 1].kind != "release":
            return
        c, g = self.contacts[n + 1], self.contacts[n]
        centre = c.position + in_hand_offset(g.yaw, c.yaw) - [0, 0, BLOCK_SIZE + RELEASE_GAP]
        entry = {"step": "support", "block": BLOCK_NAMES[c.block]}
        seen = self.find(env, img, c.block, centre, XY, 0.0, entry)
        if seen is None:
            return
        d = np.zeros(3)
        d[:2] = seen[:2] - centre[:2]
        entry["moved_cm"] = round(100 * float(np.linalg.norm(d)), 2)
        if MIN_CORRECTION < np.linalg.norm(d) < MAX_CORRECTION:
            self.support_shift[n + 1] = d
            entry["corrected_cm"] = np.round(100 * d, 2).tolist()

    def on_descent(self, env: Env, tr: JointTrajectory, k: int, *, c: Contact,
                   n: int) -> JointTrajectory:
        """Before grasp ``c``'s descent: re-localise the cube (and the next place's support) and
        shift the descent onto it."""
        img = self.frame(env)
        self.relocalise_support(env, img, n)
        expected = c.position + [0, 0, GRASP_BELOW_CENTRE]
        entry = {"step": c.kind, "block": BLOCK_NAMES[c.block], "tick": k}
        seen = self.find(env, img, c.block, expected, XY, 0.0, entry)
        if seen is None:
            return tr
        d = np.zeros(3)
        d[:2] = seen[:2] - expected[:2]
        entry["moved_cm"] = round(100 * float(np.linalg.norm(d)), 2)
        if MIN_CORRECTION < np.linalg.norm(d) < MAX_CORRECTION:
            entry["corrected_cm"] = np.round(100 * d, 2).tolist()
            return _shift(tr, d, *self.window(c), self.ik)
        return tr

    def on_lower(self, env: Env, tr: JointTrajectory, k: int, *, c: Contact, grasp: Contact,
                 n: int) -> JointTrajectory:
        """As release ``c``'s lowering starts: correct the cube's slip in the hand, then the
        support's measured displacement."""
        tr = self.correct_slip(env, tr, k, c, grasp)
        d = self.support_shift.get(n)
        return tr if d is None else _shift(tr, d, *self.window(c), self.ik)

    def _free_axis(self, env: Env) -> tuple[np.ndarray, np.ndarray]:
        """The TCP pose and the fingers' free axis (horizontal, unit), along which the cube may
        slide."""
        T = self.robot.tcp_pose(env.joints())
        a = T[:3, 0].copy()
        a[2] = 0
        a /= np.linalg.norm(a)
        return T, a

    def correct_slip(self, env: Env, tr: JointTrajectory, k: int, c: Contact,
                     grasp: Contact) -> JointTrajectory:
        """The carried cube's measured offset in the hand against the expected one: the lowering
        is shifted by the slip."""
        T, a = self._free_axis(env)
        entry = {"step": c.kind, "block": BLOCK_NAMES[grasp.block], "tick": k}
        expected = in_hand_offset(grasp.yaw, c.yaw)
        origin = T[:3, 3] + [0, 0, expected[2]]
        # along the free axis, and in height (the cube's height in the hand varies by
        # a few mm, and the camera looks down obliquely: the two are confounded)
        seen = self.find(env, self.frame(env), grasp.block, origin, np.stack([a, [0, 0, 1.0]]),
                         finger_yaw(T), entry, span=[MAX_CORRECTION, 0.01])
        if seen is None:
            entry["note"] = entry.get("note", "") + " (expected in-hand offset kept)"
            return tr
        measured = float((seen - T[:3, 3]) @ a)
        slip = measured - float(expected @ a)
        entry["in_hand_cm"] = round(100 * measured, 2)
        d = -slip * a
        if MIN_CORRECTION < abs(slip) < MAX_CORRECTION:
            entry["corrected_cm"] = np.round(100 * d, 2).tolist()
            return _shift(tr, d, *self.window(c), self.ik)
        return tr

    def on_arrival(self, env: Env, tr: JointTrajectory, k: int, *, c: Contact, grasp: Contact,
                   n: int) -> JointTrajectory:
        """The last look before letting go, the cube just above its support: the rest of the
        lowering is shifted by the cube's error along the free axis."""
        T, a = self._free_axis(env)
        entry = {"step": "before release", "block": BLOCK_NAMES[grasp.block], "tick": k}
        expected = in_hand_offset(grasp.yaw, c.yaw)
        seen = self.find(env, self.frame(env), grasp.block, T[:3, 3] + [0, 0, expected[2]],
                         np.stack([a, [0, 0, 1.0]]), finger_yaw(T), entry, span=[0.015, 0.005])
        if seen is None:
            return tr
        support = c.position + expected - [0, 0, BLOCK_SIZE + RELEASE_GAP]
        support = support + self.support_shift.get(n, np.zeros(3))
        e = float((support - seen) @ a)  # along the free axis; the fingers centre the rest
        entry["off_cm"] = round(100 * e, 2)
        if MIN_CORRECTION < abs(e) < MAX_CORRECTION:
            entry["corrected_cm"] = np.round(100 * e * a, 2).tolist()
            _, _, k_end, k_out = self.window(c)
            k_full = k + max(int(round(0.6 * RELEASE_PRE_HOLD_S / CONTROL_DT)), 1)
            return _shift(tr, e * a, k, k_full, k_end, k_out, self.ik)
        return tr

    def after_release(self, env: Env, tr: JointTrajectory, k: int, *, c: Contact,
                      grasp: Contact) -> JointTrajectory:
        """The partial stack after release ``c``, judged as :func:`executor.sim.verify.verify`
        judges the final one (logged in ``log.steps``)."""
        b = env.blocks()
        up, down = b[grasp.block], b[c.block]
        dxy = float(np.linalg.norm(up[:2] - down[:2]))
        dz = float(up[2] - down[2])
        tilt = tilt_deg(up[3:])
        ok = dxy <= XY_TOL and abs(dz - BLOCK_SIZE) <= Z_TOL and tilt <= TILT_TOL_DEG
        self.log.steps.append({
            "step": len(self.log.steps) + 1, "placed": BLOCK_NAMES[grasp.block],
            "on": BLOCK_NAMES[c.block], "ok": bool(ok), "xy_off_cm": round(100 * dxy, 2),
            "height_cm": round(100 * dz, 2), "tilt_deg": round(tilt, 1)})
        return tr
