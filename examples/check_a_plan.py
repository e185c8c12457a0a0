"""Check a hand-written joint plan, make it feasible, and execute it.

    python examples/check_a_plan.py

The kinematics see what the robot knows: the blocks localised in a camera image (a perceived
scene), not the simulator's poses; the true scene only sets up the simulation.
"""

import numpy as np

from executor.sim.env import Env
from executor.perception.localise import perceive_scene
from executor.sim.track import track
from kinematics import JointTrajectory, check, make_feasible
from kinematics.ik import TcpIK, se3
from robots import panda
from robots.scene import Scene

scene = Scene.sample("test", seed=3)  # the simulator's truth: only to simulate
env = Env()
env.reset(scene)
perceived = perceive_scene(env.render())  # the blocks the camera sees: the robot's scene model
home = panda.home()
# a posture with the TCP 2 cm *below* the table top, pointing down: a defect to catch
below, _ = TcpIK().solve(se3([0.45, -0.05, -0.02], np.diag([1.0, -1.0, -1.0])), q0=home)
plan = JointTrajectory([0.0, 1.5, 2.5, 4.0], [home, below, below, home])

report = check(plan, perceived)
print("as written:", report.summary(max_items=2))

traj, report = make_feasible(plan, perceived)  # 50 Hz, refined (mink), smoothed (casadi), re-checked
print("after make_feasible:", report.summary(max_items=2))

if report.ok:
    env.reset(scene, q=traj.q[0])
    rollout = track(env, traj)
    print("executed:", rollout.to_dict())
