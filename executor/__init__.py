"""executor: the robot side of vpc-stacking, in rooms whose imports point one way (down):

* :mod:`executor.sim`: the MuJoCo simulation, the scripted expert, data collection, tracking,
  verification and goal images;
* :mod:`executor.perception`: the blocks localised in a camera image, the hypothesis renderer;
* :mod:`executor.execution`: contact grounding, the closed loop, the plan-then-execute pipeline;
* :mod:`executor.evaluation`: executed evaluation and the planning-quality probe;
* :mod:`executor.app`: the ``vpc-stack`` command line, the meshcat viewer, the figures.

    from executor import Scene, plan_then_execute, save_replay
    result = plan_then_execute(Scene.sample(split="test", seed=3), goal="BGR")
    save_replay(result, "out/replay.html")
"""

from robots.scene import Scene

__all__ = ["Scene", "plan_then_execute", "ExecuteOptions", "save_replay", "save_result_figures"]


def __getattr__(name: str):
    """The names of the pipeline and the app, imported on first use: importing ``executor`` alone
    loads neither torch nor mujoco."""
    if name in ("plan_then_execute", "ExecuteOptions"):
        from executor.execution import pipeline  # lazy: torch, mujoco and pinocchio take seconds

        return getattr(pipeline, name)
    if name == "save_replay":
        from executor.app.viewer import save_replay  # lazy: meshcat, mujoco

        return save_replay
    if name == "save_result_figures":
        from executor.app.figures import save_result_figures  # lazy: matplotlib, torch

        return save_result_figures
    raise AttributeError(f"module 'executor' has no attribute {name!r}")
