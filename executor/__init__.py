"""executor: MuJoCo simulation, scripted expert, data collection, closed-loop execution,
verification, grounding, meshcat viewer and the plan-then-execute pipeline.

    from executor import Scene, plan_then_execute
    result = plan_then_execute(Scene.sample(split="test", seed=3), goal="BGR")
"""

from robots.scene import Scene

__all__ = ["Scene", "plan_then_execute"]


def __getattr__(name):  # import the heavy pipeline lazily
    if name == "plan_then_execute":
        from executor.pipeline import plan_then_execute

        return plan_then_execute
    raise AttributeError(name)
