"""Evaluation: plan-then-execute on a dataset's test episodes (:mod:`.evaluate`) and the
planning-quality probe of a training model (:mod:`.probe`). Imports the execution room and below."""
