"""Regenerate the README's pictures with the tool itself.

    .venv/bin/python docs/make_images.py [--preset draft] [--scenes default,soot,...]

Bakes sample_meshes/building.obj with every shipped scene (the rust scene on
sample_meshes/bracket.obj, whose iron bracket is the rust source) and renders before/after
previews into docs/images/ (the k_w figure is made by `docs/make_kw_figure.py`, the exposure
figure by `docs/make_exposure_figure.py`).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from stainbake.bakery import bake
from stainbake.config import list_scenes
from stainbake.preview import render_preview

ROOT = Path(__file__).resolve().parent.parent
IMAGES = ROOT / "docs" / "images"
#: scenes shown on another sample than the building
SCENE_MODELS = {"rust": ROOT / "sample_meshes" / "bracket.obj"}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--preset", default="standard")
    p.add_argument("--model", default=str(ROOT / "sample_meshes" / "building.obj"))
    p.add_argument("--scenes", default=",".join(list_scenes()))
    p.add_argument("--out", default=str(ROOT / "out" / "images"))
    p.add_argument("--size", default="420x520")
    p.add_argument("--view", default="iso")
    args = p.parse_args(argv)
    w, h = (int(v) for v in args.size.split("x"))
    IMAGES.mkdir(parents=True, exist_ok=True)
    for scene in args.scenes.split(","):
        model = SCENE_MODELS.get(scene, Path(args.model))
        out = Path(args.out) / scene
        bake(model, out_dir=out, scene=scene, preset=args.preset, quiet=True)
        image = IMAGES / f"{model.stem}_{scene}.png"
        render_preview(out / f"{model.stem}.glb", image, compare=model, size=(w, h), view=args.view)
        print(image)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
