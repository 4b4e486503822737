"""The k_w figure (after Tanaka & Tokoi's Figure 7): the Stanford bunny at three interfacial
tension coefficients, side by side, made by the tool.

    .venv/bin/python docs/make_kw_figure.py [--model ../shared/assets/stanford-bunny/stanford-bunny.obj]
        [--kw 500,2500,12500] [--preset draft]

Each bake uses the default scene with only ``effects.adhesion.k_w`` changed (``--set``); the panels show the
baked dirt map (dirt dark) from the same camera, written to docs/images/kw_bunny.png.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from PIL import Image

from stainbake.bakery import bake
from stainbake.preview import render_preview

ROOT = Path(__file__).resolve().parent.parent


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--model", default=str(ROOT.parent / "shared" / "assets" / "stanford-bunny" / "stanford-bunny.obj"))
    p.add_argument("--kw", default="500,2500,12500")
    p.add_argument("--preset", default="draft")
    p.add_argument("--out", default=str(ROOT / "out" / "kw"))
    p.add_argument("--image", default=str(ROOT / "docs" / "images" / "kw_bunny.png"))
    p.add_argument("--view", default="front")
    p.add_argument("--map", default="dirt", help="baked map to show (dirt dark); 'albedo' for the colour")
    args = p.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    panels = []
    for k_w in (float(v) for v in args.kw.split(",")):
        bake(Path(args.model), out_dir=out / f"kw{k_w:g}", scene="default", preset=args.preset, quiet=True,
             overrides={"effects": {"adhesion": {"k_w": k_w}}})          # as --set effects.adhesion.k_w=...
        glb = out / f"kw{k_w:g}" / (Path(args.model).stem + ".glb")
        png = render_preview(glb, out / f"kw{k_w:g}.png", size=(420, 420), view=args.view,
                             title=f"k_w = {k_w:g}", show_map=None if args.map == "albedo" else args.map)
        panels.append(Image.open(png).convert("RGB"))
        print(png)
    sheet = Image.new("RGB", (sum(p.width for p in panels), max(p.height for p in panels)), "white")
    x = 0
    for panel in panels:
        sheet.paste(panel, (x, 0))
        x += panel.width
    Path(args.image).parent.mkdir(parents=True, exist_ok=True)
    sheet.save(args.image)
    print(args.image)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
