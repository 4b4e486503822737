"""Studies of what the bake's accuracy costs: ``stainbake bench accuracy`` (:mod:`.accuracy`).

:mod:`.factors` the settings varied and their levels, :mod:`.bakes` the study's bakes (each in a
child process, :mod:`.worker`, on the engine's stage cache), :mod:`.metrics` and :mod:`.compare`
the map errors, :mod:`.presets` the proposed presets, :mod:`.report` and :mod:`.plot` the outputs.
"""
