"""executor.sim.track (closed loop) and executor.app.viewer (meshcat HTML, headless Chromium)."""

import shutil
import subprocess

import numpy as np
import pytest

from executor.sim.env import Env
from executor.sim.expert import Expert
from executor.sim.track import track
from executor.sim.verify import verify
from kinematics.trajectory import JointTrajectory
from robots import panda
from robots.scene import CONTROL_DT, Scene


@pytest.fixture(scope="module")
def demo():
    return Expert().run(Scene.sample("test", seed=201), "RBG", render=False)


def test_expert_trajectory_replays_through_track(demo):
    env = Env()
    env.reset(demo.scene)
    r = track(env, JointTrajectory.uniform(demo.targets, CONTROL_DT), render_every=100)
    assert not r.stopped_early, r.stop_reason
    assert verify(env.blocks(), "RBG", env.block_velocities()).success
    assert len(r.frames) == len(r.frame_ticks) > 0 and r.frames[0].shape == (64, 64, 3)
    assert r.joints.shape == r.targets.shape and r.blocks.shape[1:] == (3, 7)


def test_track_stops_on_tracking_error():
    env = Env()
    env.reset(Scene.sample("test", seed=0))
    q = np.tile(panda.home(), (3, 1))
    q[1:, 0] = 2.5  # an instantaneous 2.5 rad jump of joint 1 that the servos cannot follow
    r = track(env, JointTrajectory([0.0, 0.02, 1.0], q))
    assert r.stopped_early and "tracking error" in r.stop_reason and "panda_joint1" in r.stop_reason


def test_track_stops_on_contact_force():
    env = Env()
    scene = Scene(cells=[[4, 4], [0, 0], [7, 7]], split="test")
    env.reset(scene)
    # drive the hand straight down through the red block into the table
    from kinematics.ik import TcpIK, se3

    ik = TcpIK()
    p = scene.blocks[0] - [0, 0, 0.06]
    q_low, _ = ik.solve(se3(p, np.diag([1.0, -1.0, -1.0])), q0=panda.home())
    traj = JointTrajectory([0.0, 2.0], np.stack([panda.home(), q_low]))
    # normal grasps press with 8-20 N; pushing through the block into the table ~40 N
    r = track(env, traj, max_tracking_error=10.0, max_contact_force=30.0)
    assert r.stopped_early and "contact force" in r.stop_reason


@pytest.fixture(scope="module")
def replay_html(tmp_path_factory, demo):
    from executor.app.viewer import Viewer

    v = Viewer()
    try:
        n = v.animate(np.arange(len(demo.joints)) * CONTROL_DT, demo.joints, demo.blocks, fps=5)
        path = v.save_html(tmp_path_factory.mktemp("html") / "replay.html")
    finally:
        v.close()
    return path, n


def test_static_html_is_standalone(replay_html):
    path, n = replay_html
    html = path.read_text()
    assert n > 10 and len(html) > 1_000_000
    assert html.count("<script") >= 2  # the viewer JS and the embedded scene commands
    assert "http://" not in html.replace("http://www.w3.org", "")  # no network resources


def _chromium() -> str | None:
    return shutil.which("chromium") or shutil.which("chromium-browser")


@pytest.mark.skipif(_chromium() is None,
                    reason="headless Chromium not installed (Debian package `chromium`; "
                           ".ci/run installs it)")
def test_html_renders_robot_in_headless_chromium(replay_html, tmp_path):
    from PIL import Image

    path, _ = replay_html
    shot = tmp_path / "shot.png"
    cmd = [_chromium(), "--headless=new", "--no-sandbox", "--disable-gpu", "--use-angle=swiftshader",
           "--enable-unsafe-swiftshader", "--disable-background-networking",
           "--disable-component-update", "--disable-sync", "--no-first-run",
           f"--user-data-dir={tmp_path / 'profile'}", "--window-size=480,360",
           "--virtual-time-budget=8000", f"--screenshot={shot}", path.as_uri()]
    subprocess.run(cmd, capture_output=True, timeout=240)
    img = np.asarray(Image.open(shot).convert("RGB")).astype(int)
    # the robot: bright, unsaturated (white/grey) pixels on the coloured meshcat background
    grey = (np.ptp(img, axis=-1) < 25) & (img.mean(-1) > 150)
    blockish = ((img[..., 0] > 150) & (img[..., 1] < 80) & (img[..., 2] < 80)).sum()
    assert grey[40:].sum() > 300, grey.sum()  # skip the "Open Controls" bar at the top
    assert blockish > 5


def _listening(pid: int) -> list[tuple[str, int]]:
    import psutil

    return [(c.laddr.ip, c.laddr.port) for c in psutil.Process(pid).net_connections(kind="inet")
            if c.status == psutil.CONN_LISTEN]


def test_view_serve_binds_localhost_only_and_its_server_dies_with_the_parent(tmp_path):
    """`vpc-stack view --serve`: every socket the meshcat server listens on is 127.0.0.1, and
    after a SIGKILL of vpc-stack the server exits and its ports close within 5 s. A viewer that
    only exports the standalone page (run, demo) listens on no network port at all."""
    import json
    import subprocess
    import sys
    import time

    import psutil

    from executor.app.viewer import Viewer

    d = tmp_path / "out"
    d.mkdir()
    (d / "replay.html").write_text("<html></html>")
    (d / "result.json").write_text(json.dumps({"scene": {"blocks": [[0.5, -0.1, 0.025], [0.5, 0.0, 0.025],
                                                                   [0.5, 0.1, 0.025]]}}))
    cli = subprocess.Popen([sys.executable, "-m", "executor.app.cli", "view", str(d), "--serve"],
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        lines = []
        while not lines or "meshcat server at" not in lines[-1]:
            lines.append(cli.stdout.readline())
            assert lines[-1], (lines, cli.stderr.read())  # it exited before serving
        assert "meshcat server at http://127.0.0.1:" in lines[-1], lines
        (server,) = psutil.Process(cli.pid).children()
        ports = _listening(server.pid)
        assert ports and all(ip == "127.0.0.1" for ip, _ in ports), ports
    finally:
        cli.kill()
        cli.wait()
    def gone() -> bool:
        return not server.is_running() or server.status() == psutil.STATUS_ZOMBIE

    def still_listening() -> set:
        return {(c.laddr.ip, c.laddr.port) for c in psutil.net_connections(kind="inet")
                if c.status == psutil.CONN_LISTEN} & set(ports)

    t0 = time.monotonic()  # the server exits and its ports close within 5 s of the parent's death
    while (not gone() or still_listening()) and time.monotonic() - t0 < 5:
        time.sleep(0.1)
    assert gone(), "the server outlived its parent"
    assert not still_listening(), still_listening()

    v = Viewer(web=False)
    try:
        assert _listening(v._server.proc.pid) == []
        with pytest.raises(Exception, match="serves no web page"):
            v.url
        assert len(v.static_html()) > 100_000
    finally:
        v.close()
