"""Studies of what the bake's accuracy costs: ``stainbake bench accuracy`` (:mod:`.accuracy`).

:mod:`.metrics` compares baked maps (numpy only), :mod:`.worker` runs one bake in a child
process and measures its peak memory, :mod:`.plot` draws error-versus-time charts.
"""
