import os

import pytest

os.environ.setdefault("MUJOCO_GL", "egl")


@pytest.fixture
def one_torch_thread():
    """Run a test with one torch thread (small models are faster so, and CI has 2 cores)."""
    import torch

    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


@pytest.fixture(scope="session")
def tiny_run(tmp_path_factory):
    """A tiny VPC model trained for one epoch on two collected episodes (a run directory)."""
    import vpc
    from executor.sim.collect import collect

    d = tmp_path_factory.mktemp("tiny_run")
    data = d / "train.h5"
    collect("train", 2, 0, data, workers=1, progress=False)
    vpc.train(data, d / "run", vpc.VPCConfig.from_preset("tiny"), epochs=1, progress=False)
    return d / "run"


@pytest.fixture(scope="session")
def scene():
    """The kinematics tests' scene: train split, seed 0."""
    from robots.scene import Scene

    return Scene.sample("train", seed=0)


@pytest.fixture(scope="session")
def plan(scene):
    """The scripted pick-and-place plan of ``scene`` (goal RGB) at 50 waypoints, like a decoded
    plan (JointTrajectory is read-only, so one copy serves every test)."""
    from kinematics.synthetic import pick_and_place_plan

    return pick_and_place_plan(scene, "RGB")
