"""Execution: contact grounding (:mod:`.contact`), the closed loop (:mod:`.closed_loop`), what a
decoded plan picks, places and attends to (:mod:`.reading`) and the plan-then-execute pipeline
(:mod:`.pipeline`). Imports perception and the simulation, never evaluation or the app."""
