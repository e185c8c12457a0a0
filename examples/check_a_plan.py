"""Check a hand-written joint plan, make it feasible, and execute it.

    python examples/check_a_plan.py
"""

import numpy as np

from executor.env import Env
from executor.track import track
from kinematics import JointTrajectory, check, make_feasible
from kinematics.ik import TcpIK, se3
from robots import panda
from robots.scene import Scene

scene = Scene.sample("test", seed=3)
home = panda.home()
# a posture with the TCP 2 cm *below* the table top, pointing down: a defect to catch
below, _ = TcpIK().solve(se3([0.45, -0.05, -0.02], np.diag([1.0, -1.0, -1.0])), q0=home)
plan = JointTrajectory([0.0, 1.5, 2.5, 4.0], [home, below, below, home])

report = check(plan, scene)
print("as written:", report.summary(max_items=2))

traj, report = make_feasible(plan, scene)  # 50 Hz, refined (mink), smoothed (casadi), re-checked
print("after make_feasible:", report.summary(max_items=2))

if report.ok:
    env = Env()
    env.reset(scene)
    rollout = track(env, traj)
    print("executed:", rollout.to_dict())
