# Two commands do all set-up on a fresh machine (Python 3.11, nothing else):
#   make demo   - create .venv, install stainbake, bake a shipped sample mesh, render a preview
#   make test   - create .venv, install stainbake[test] (+ the glTF validator if npm exists), run the tests
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV   := .venv
BIN    := $(VENV)/bin
DEMO   ?= sample_meshes/building.obj
DEMO_OUT ?= out/demo

.PHONY: demo test test-all test-blender venv validator clean

$(BIN)/stainbake: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e '.[test]'
	@touch $@

venv: $(BIN)/stainbake

# The Khronos glTF-Validator (npm package gltf-validator), used by the tests when node is present.
validator:
	@if command -v npm >/dev/null 2>&1; then \
	  [ -d tests/.node/node_modules/gltf-validator ] || npm install --silent --no-audit --no-fund --prefix tests/.node gltf-validator >/dev/null; \
	else echo "npm not found: glTF-Validator tests will be skipped"; fi

demo: venv
	$(BIN)/stainbake $(DEMO) --preset draft -o $(DEMO_OUT)
	$(BIN)/stainbake preview $(DEMO_OUT)/$(basename $(notdir $(DEMO))).glb --compare $(DEMO) -o $(DEMO_OUT)/preview.png

test: venv validator
	$(BIN)/python -m pytest -m "not slow" -q

test-all: venv validator
	$(BIN)/python -m pytest -q

# Optional: import a bake into real Blender (bpy 5.0.1 wheels need Python 3.11; ~0.8 GB; its own
# venv because bpy pins numpy 1.26).
test-blender:
	$(PYTHON) -m venv .venv-blender
	.venv-blender/bin/python -m pip install -q --upgrade pip
	.venv-blender/bin/python -m pip install -q bpy==5.0.1 -e '.[test]'
	.venv-blender/bin/python -m pytest tests/test_blender.py -q

clean:
	rm -rf $(VENV) .venv-blender out tests/.node .pytest_cache
