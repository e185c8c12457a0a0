"""The simulation: the MuJoCo scene (:mod:`.env`), the scripted expert (:mod:`.expert`), dataset
collection (:mod:`.collect`), joint tracking (:mod:`.track`), outcome verification
(:mod:`.verify`) and goal images (:mod:`.goal`). The lowest room: it imports no other room."""
