"""Planning in bfloat16 vs float32 (issue 12's bf16 lever, with its quality check): the same
validation episodes planned with ``precision="float32"`` and ``"bfloat16"`` under the default
protocol (the amortised encoder's intention, no search) and the probe's cheap error regression
(1 restart x 8 samples x 10 epochs); per protocol and precision the pick-and-place order, the
grasp error and the wall time, and how often the two precisions pick the same order.

    MUJOCO_GL=egl python bench/plan_precision.py runs/shipped --data data/val.h5 --episodes 45 [--threads 2]

bf16 pays only where the CPU computes it natively (AMX / AVX512-BF16) or on a GPU; on an
AVX2-only CPU it is emulated, so the times there say nothing about the lever, the plans do.
"""

from __future__ import annotations

import json
import os
import sys
import time
import warnings

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
os.environ.setdefault("MUJOCO_GL", "egl")

import _episodes  # noqa: E402  (bench/_episodes.py, beside this script)


def main() -> int:
    a = _episodes.parser(__doc__, episodes=45).parse_args()

    import numpy as np

    import vpc
    from executor.evaluation.probe import PROBE_PROTOCOL, plan_metrics, summarise
    from vpc.hardware import cpu_has_native_bf16

    model, ps = _episodes.model_and_episodes(a)
    Tg = model.config.prefix_len
    args = (list(ps.images[:, :Tg]), list(ps.joints[:, :Tg]), list(ps.images[:, -1]))
    protocols = {"default": vpc.Protocol(), "probe ER 1x8x10": PROBE_PROTOCOL}
    out: dict = {"run": a.run, "data": a.data, "episodes": ps.index, "native_bf16": cpu_has_native_bf16(),
                 "threads": a.threads, "rows": {}}
    print(f"{a.run} on {len(ps.index)} episodes of {a.data}; native bf16: {out['native_bf16']}")
    for name, protocol in protocols.items():
        picks = {}
        for precision in ("float32", "bfloat16"):
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)  # the emulation warning: said above
                t0 = time.perf_counter()
                plans = vpc.plan_batch(model, *args, protocol.with_fields(precision=precision), seed=0)
                wall = time.perf_counter() - t0
            rows = [plan_metrics(p.joints, b, g) for p, b, g in zip(plans, ps.blocks0, ps.goals)]
            picks[precision] = [tuple(r["picks"] or ()) + tuple(r["places"] or ()) for r in rows]
            s = summarise(rows)
            r = out["rows"][f"{name} / {precision}"] = {"order": s["order"], "grasp_xy_cm": s["grasp_xy_cm"],
                                                       "grasp_z_cm": s["grasp_z_cm"], "wall_s": wall,
                                                       "s0": np.stack([p.s0 for p in plans]).tolist()}
            print(f"{name:16s} {precision:9s} order {100 * r['order']:5.1f} %  grasp xy {r['grasp_xy_cm']:.2f} cm "
                  f"z {r['grasp_z_cm']:.2f} cm  {wall:7.1f} s", flush=True)
        same = float(np.mean([x == y for x, y in zip(picks["float32"], picks["bfloat16"])]))
        s32 = np.asarray(out["rows"][f"{name} / float32"]["s0"])
        s16 = np.asarray(out["rows"][f"{name} / bfloat16"]["s0"])
        d = float(np.mean(np.linalg.norm(s16 - s32, axis=1) / np.linalg.norm(s32, axis=1)))
        out["rows"][f"{name} / agreement"] = {"same_picks_and_places": same, "s0_relative_distance": d}
        print(f"{name:16s} bf16 vs fp32: same picks and places {100 * same:.0f} %, chosen s0 differs by "
              f"{100 * d:.2f} % (relative)")
    if a.json:
        from vpc.files import atomic_write_json

        atomic_write_json(a.json, out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
