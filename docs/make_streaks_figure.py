"""The fine-streaks figure: the plate with a protruding block and the car-like body with a door
mirror, each baked with the default scene and with the streaks scene (the default plus the
effect rivulets), the dirt map side by side with a close-up below the protrusion, made by the tool.

    .venv/bin/python docs/make_streaks_figure.py [--preset draft] [--map dirt] [--no-bake]

Rows: sample_meshes/plate.obj, sample_meshes/car.obj; panels: the default scene, the streaks
scene, each with its close-up; the two bakes of a model share the rain (the rivulets act in the
expose stage).  Written to docs/images/streaks_plate.png (both rows).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

from PIL import Image, ImageDraw, ImageFont

from figures import save_side_by_side

ROOT = Path(__file__).resolve().parent.parent

#: The models and where their close-ups look (fractions of the rendered view: left, top, right,
#: bottom): below the block, below the mirror.
MODELS = {"plate": (0.3, 0.4, 0.7, 0.8), "car": (0.5, 0.3, 0.8, 0.7)}


def label(panel: Image.Image, text: str) -> Image.Image:
    draw = ImageDraw.Draw(panel)
    draw.rectangle((0, 0, panel.width, 40), fill="white")
    draw.text((10, 6), text, fill=(0, 0, 0), font=ImageFont.load_default(size=22))
    return panel


def row(model: Path, args, run) -> Image.Image:
    panels = []
    for scene, name in (("default", "default scene"), ("streaks", "with rivulets (scene streaks)")):
        out = Path(args.out) / model.stem / scene
        if args.no_bake:
            if not (out / f"{model.stem}.glb").exists():
                print(f"make_streaks_figure: --no-bake but no {model.stem}.glb in {out}; bake it there "
                      "first or drop --no-bake", file=sys.stderr)
                raise SystemExit(2)
        else:
            subprocess.run(run + [str(model), "-o", str(out), "--scene", scene, "--preset", args.preset,
                                  "--cache-dir", str(Path(args.out) / "cache"), "--quiet"], check=True)
        picture = out / f"{model.stem}_{args.map}_view.png"
        subprocess.run(run + ["preview", str(out / f"{model.stem}.glb"), "--map", args.map, "-o", str(picture),
                              "--size", args.size], check=True, stdout=subprocess.DEVNULL)
        image = Image.open(picture).convert("RGB")
        w, h = image.size
        l, t, r, b = MODELS.get(model.stem, (0.25, 0.1, 0.55, 0.4))
        close = image.crop((int(l * w), int(t * h), int(r * w), int(b * h))).resize((w, h), Image.LANCZOS)
        panels += [label(image, f"{model.stem}: {name}"), label(close, f"{model.stem}: {name}, close-up")]
    sheet = Image.new("RGB", (sum(p.width for p in panels), max(p.height for p in panels)), "white")
    x = 0
    for panel in panels:
        sheet.paste(panel, (x, 0))
        x += panel.width
    return sheet


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--models", nargs="+", default=[str(ROOT / "sample_meshes" / f"{m}.obj") for m in MODELS])
    p.add_argument("--preset", default="standard")
    p.add_argument("--map", default="dirt")
    p.add_argument("--out", default=str(ROOT / "out" / "streaks"))
    p.add_argument("--image", default=str(ROOT / "docs" / "images" / "streaks_plate.png"))
    p.add_argument("--size", default="520x520")
    p.add_argument("--no-bake", action="store_true",
                   help="render the bakes already under --out/<model>/<scene> (e.g. made on a GPU machine)")
    args = p.parse_args(argv)
    run = [sys.executable, "-m", "stainbake.cli"]
    rows = [row(Path(m), args, run) for m in args.models]
    sheet = Image.new("RGB", (max(r.width for r in rows), sum(r.height for r in rows)), "white")
    y = 0
    for r in rows:
        sheet.paste(r, (0, y))
        y += r.height
    save_side_by_side([sheet], Path(args.image))
    print(args.image)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
