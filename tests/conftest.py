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
    from executor.collect import collect

    d = tmp_path_factory.mktemp("tiny_run")
    data = d / "train.h5"
    collect("train", 2, 0, data, workers=1, progress=False)
    vpc.train(data, d / "run", vpc.VPCConfig.from_preset("tiny"), epochs=1, progress=False)
    return d / "run"
