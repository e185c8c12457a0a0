"""Show an expert demonstration in meshcat and write a standalone HTML replay.

    python examples/view_in_meshcat.py [out.html]
"""

import sys

import numpy as np

from executor.sim.expert import Expert
from executor.app.viewer import Viewer
from robots.scene import CONTROL_DT, Scene

out = sys.argv[1] if len(sys.argv) > 1 else "out/expert_replay.html"
demo = Expert().run(Scene.sample("test", seed=3), "GBR", render=False)
print("expert:", demo.outcome.reason)

viewer = Viewer()  # starts a meshcat server on 127.0.0.1 (see viewer.url)
viewer.animate(np.arange(len(demo.joints)) * CONTROL_DT, demo.joints, demo.blocks, fps=10)
print("wrote", viewer.save_html(out))
viewer.close()
