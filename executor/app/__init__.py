"""The app: the ``vpc-stack`` command line (:mod:`.cli`), the meshcat viewer (:mod:`.viewer`) and
its server (:mod:`.meshcat_server`), the result figures (:mod:`.figures`). The top room."""
