"""The asset side of stainbake: load a model file, unwrap it, export the baked glTF.

Submodules: :mod:`.load` (load_model), :mod:`.unwrap` (unwrap_model), :mod:`.export` (build_glb),
:mod:`.gltf` (the source glTF kept and written back), :mod:`.materials` (the output texture sets).
"""
