"""Perception: the blocks localised in a camera image (:mod:`.localise`) and the hypothesis
renderer that finds one cube's pose by analysis by synthesis (:mod:`.hypothesis`). Imports only
the simulation room (the renderer renders the scene model in it)."""
