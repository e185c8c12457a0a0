"""The viewer's meshcat server: bound to one host, or to no TCP port at all, and tied to its parent.

meshcat's own launcher (``meshcat.Visualizer()`` -> ``meshcat.servers.zmqserver``) starts its
tornado file server with ``Application.listen(port)``, which binds every interface
(``0.0.0.0`` and ``::``), detached from its parent's process group, so that it outlives a
parent killed by SIGKILL or SIGTERM. This module runs meshcat's own bridge (``ZMQWebSocketBridge``) instead with

- the web server bound to ``--host`` only (default ``127.0.0.1``), or, with ``--no-web``, no web
  server: exporting a standalone page needs only the scene tree, which travels over the
  ZeroMQ socket, and ``--zmq-url ipc://...`` keeps that off the network too;
- its life tied to the parent's: Linux's ``PR_SET_PDEATHSIG`` delivers SIGTERM when the parent
  dies, and a watchdog thread exits when the parent pid changes (the fallback elsewhere).

:func:`start` launches it and returns once it listens; :class:`executor.app.viewer.Viewer` uses it.

    python -m executor.app.meshcat_server [--host 127.0.0.1] [--no-web] [--zmq-url URL]
"""

from __future__ import annotations

import argparse
import ctypes
import os
import re
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass

from executor.errors import ExecutorError

#: The only host the server binds unless told otherwise.
LOCALHOST = "127.0.0.1"
_PR_SET_PDEATHSIG = 1
_START_TIMEOUT_S = 30.0


@dataclass
class Server:
    """A running server: its process, its ZeroMQ url and its web url (None with ``web=False``)."""

    proc: subprocess.Popen
    zmq_url: str
    web_url: str | None

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait()


def start(host: str = LOCALHOST, web: bool = True, zmq_url: str | None = None) -> Server:
    """Start the server in a child process that dies with this one; returns once it listens.

    Args:
        host: the interface of the web server (and of the ZeroMQ socket when ``zmq_url`` is None).
        web: serve the viewer page over HTTP; False opens no web port (a standalone-page export).
        zmq_url: the ZeroMQ endpoint (e.g. ``ipc:///tmp/x/meshcat.ipc``); None: a free TCP port
            on ``host``.
    """
    args = [sys.executable, "-u", "-m", "executor.app.meshcat_server", "--host", host]
    if not web:
        args.append("--no-web")
    if zmq_url is not None:
        args += ["--zmq-url", zmq_url]
    proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    found: dict[str, str] = {}
    deadline = time.monotonic() + _START_TIMEOUT_S
    while len(found) < 2:
        line = proc.stdout.readline()
        if not line:
            err = proc.stderr.read().strip().splitlines()
            proc.wait()
            raise ExecutorError(f"the meshcat server exited before it listened (exit code {proc.returncode}): "
                                f"{err[-1] if err else 'no message'}")
        m = re.match(r"^(zmq_url|web_url)=(.*)$", line.strip())
        if m:
            found[m.group(1)] = m.group(2)
        if time.monotonic() > deadline:
            proc.kill()
            raise ExecutorError(f"the meshcat server did not listen within {_START_TIMEOUT_S:.0f} s")
    return Server(proc, found["zmq_url"], found["web_url"] if web else None)


def _die_with_parent(parent: int) -> None:
    """SIGTERM on the parent's death (Linux), and a watchdog for where that is missing."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)
    except (OSError, AttributeError):
        pass
    if os.getppid() != parent:  # the parent died before prctl took effect
        os._exit(0)

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(0.5)
        os._exit(0)

    threading.Thread(target=watch, daemon=True).start()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--host", default=LOCALHOST, help=f"interface to bind (default {LOCALHOST})")
    ap.add_argument("--no-web", dest="web", action="store_false", help="no web server (no HTTP port)")
    ap.add_argument("--zmq-url", default=None, help="ZeroMQ endpoint (default: a free TCP port on --host)")
    a = ap.parse_args(argv)
    _die_with_parent(os.getppid())
    signal.signal(signal.SIGTERM, lambda *_: os._exit(0))

    import tornado.web  # lazy: only the server process needs it, not the viewer importing start()
    from meshcat.servers import zmqserver  # lazy (as above)

    listen = tornado.web.Application.listen

    def bound_listen(app, port, *args, **kwargs):
        if not a.web:
            return None  # nothing listens: the bridge only keeps the scene tree
        return listen(app, port, *args, address=a.host, **kwargs)

    tornado.web.Application.listen = bound_listen  # meshcat passes no address: bind --host only
    bridge = zmqserver.ZMQWebSocketBridge(zmq_url=a.zmq_url, host=a.host)
    print(f"zmq_url={bridge.zmq_url}")
    print(f"web_url={bridge.web_url}")
    try:
        bridge.run()
    except KeyboardInterrupt:
        pass
    return 0


if __name__ == "__main__":
    sys.exit(main())
