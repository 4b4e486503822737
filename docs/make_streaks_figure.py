"""The fine-streaks figure: one model baked without and with the effect rivulets, the dirt map
side by side (and a close-up of each), made by the tool.

    .venv/bin/python docs/make_streaks_figure.py [--model sample_meshes/plate.obj] [--preset standard]

Panels: the default scene, the streaks scene (the default plus rivulets); the two bakes share
the rain (the rivulets act in the expose stage), written to docs/images/streaks_plate.png.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

from PIL import Image, ImageDraw, ImageFont

from figures import save_side_by_side

ROOT = Path(__file__).resolve().parent.parent


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--model", default=str(ROOT / "sample_meshes" / "plate.obj"))
    p.add_argument("--preset", default="standard")
    p.add_argument("--map", default="dirt")
    p.add_argument("--out", default=str(ROOT / "out" / "streaks"))
    p.add_argument("--image", default=str(ROOT / "docs" / "images" / "streaks_plate.png"))
    p.add_argument("--size", default="520x520")
    args = p.parse_args(argv)
    model = Path(args.model)
    run = [sys.executable, "-m", "stainbake.cli"]
    panels = []
    for scene, label in (("default", "default scene"), ("streaks", "with rivulets (scene streaks)")):
        out = Path(args.out) / scene
        subprocess.run(run + [str(model), "-o", str(out), "--scene", scene, "--preset", args.preset,
                              "--cache-dir", str(Path(args.out) / "cache"), "--quiet"], check=True)
        picture = out / f"{model.stem}_{args.map}_view.png"
        subprocess.run(run + ["preview", str(out / f"{model.stem}.glb"), "--map", args.map, "-o", str(picture),
                              "--size", args.size], check=True, stdout=subprocess.DEVNULL)
        image = Image.open(picture).convert("RGB")
        w, h = image.size
        close = image.crop((int(0.25 * w), int(0.1 * h), int(0.55 * w), int(0.4 * h))).resize((w, h), Image.LANCZOS)
        for panel, text in ((image, label), (close, f"{label}, close-up")):
            draw = ImageDraw.Draw(panel)
            draw.rectangle((0, 0, panel.width, 40), fill="white")
            draw.text((10, 6), text, fill=(0, 0, 0), font=ImageFont.load_default(size=22))
            panels.append(panel)
    save_side_by_side(panels, Path(args.image))
    print(args.image)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
