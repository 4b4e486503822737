"""What the figure scripts in docs/ share."""

from __future__ import annotations

from pathlib import Path

from PIL import Image


def save_side_by_side(panels: list[Image.Image], path: Path) -> Path:
    """Paste ``panels`` left to right on white and save the sheet as ``path``."""
    sheet = Image.new("RGB", (sum(p.width for p in panels), max(p.height for p in panels)), "white")
    x = 0
    for panel in panels:
        sheet.paste(panel, (x, 0))
        x += panel.width
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    sheet.save(path)
    return path
