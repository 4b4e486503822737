"""Error-versus-time charts on log-log axes: matplotlib when it is installed (the ``plot`` extra),
otherwise drawn with PIL so the study needs only the project's own dependencies."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

#: Line colours (RGB), one per series in order.
PALETTE = [(31, 119, 180), (214, 39, 40), (44, 160, 44), (148, 103, 189), (255, 127, 14),
           (140, 86, 75), (227, 119, 194), (23, 190, 207)]


@dataclass
class Chart:
    """What to draw: ``series`` label -> [(x, y), ...] (lines with dots), ``markers`` (label, x, y)
    (stars), an optional horizontal ``band`` (label, low, high) such as the noise floor."""

    title: str
    x_label: str
    y_label: str
    series: dict[str, list[tuple[float, float]]] = field(default_factory=dict)
    markers: list[tuple[str, float, float]] = field(default_factory=list)
    band: tuple[str, float, float] | None = None
    point_labels: dict[str, list[str]] = field(default_factory=dict)   # series label -> one text per point

    def points(self) -> list[tuple[float, float]]:
        pts = [p for line in self.series.values() for p in line] + [(x, y) for _, x, y in self.markers]
        return [(x, y) for x, y in pts if _positive(x) and _positive(y)]


def _positive(v) -> bool:
    return v is not None and math.isfinite(v) and v > 0


def have_matplotlib() -> bool:
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        return False
    return True


def draw(chart: Chart, path: Path, backend: str = "auto") -> str:
    """Write ``chart`` as a PNG at ``path``; returns the backend used ("matplotlib" or "pil")."""
    if backend == "matplotlib" or (backend == "auto" and have_matplotlib()):
        _draw_matplotlib(chart, path)
        return "matplotlib"
    _draw_pil(chart, path)
    return "pil"


def _draw_matplotlib(chart: Chart, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(9, 6), dpi=110)
    for k, (label, line) in enumerate(chart.series.items()):
        pts = [(x, y) for x, y in line if _positive(x) and _positive(y)]
        if pts:
            colour = [c / 255 for c in PALETTE[k % len(PALETTE)]]
            ax.plot(*zip(*pts), "-o", color=colour, label=label, markersize=4)
            for (x, y), text in zip(line, chart.point_labels.get(label, [])):
                if _positive(x) and _positive(y):
                    ax.annotate(text, (x, y), textcoords="offset points", xytext=(3, -10), fontsize=7, color=colour)
    if chart.band is not None and _positive(chart.band[2]):
        label, low, high = chart.band
        if high > low > 0:
            ax.axhspan(low, high, color="0.85", label=label)
        else:
            ax.axhline(high, color="0.6", linestyle="--", label=label)
    for label, x, y in chart.markers:
        if _positive(x) and _positive(y):
            ax.plot([x], [y], "*", color="black", markersize=12)
            ax.annotate(label, (x, y), textcoords="offset points", xytext=(6, 6))
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel(chart.x_label)
    ax.set_ylabel(chart.y_label)
    ax.set_title(chart.title)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def _decades(lo: float, hi: float) -> tuple[float, float]:
    """log10 axis range covering [lo, hi] with a little margin, at least a factor 10 wide."""
    a, b = math.log10(lo), math.log10(hi)
    if b - a < 1.0:
        mid = 0.5 * (a + b)
        a, b = mid - 0.5, mid + 0.5
    margin = 0.05 * (b - a)
    return a - margin, b + margin


def _ticks(a: float, b: float) -> list[float]:
    """Tick values (1, 2, 5 x 10^k) inside log10 range [a, b]; decades only when wide."""
    steps = (1,) if b - a > 4 else (1, 2, 5)
    out = []
    for k in range(math.floor(a), math.ceil(b) + 1):
        for s in steps:
            v = s * 10.0 ** k
            if a <= math.log10(v) <= b:
                out.append(v)
    return out


def _label(v: float) -> str:
    return f"{v:g}" if 1e-3 <= v < 1e4 else f"{v:.0e}"


def _draw_pil(chart: Chart, path: Path, size: tuple[int, int] = (1100, 660)) -> None:
    from PIL import Image, ImageDraw, ImageFont

    width, height = size
    left, right, top, bottom = 90, 300, 50, 70
    image = Image.new("RGB", size, "white")
    ink = ImageDraw.Draw(image)
    try:
        font = ImageFont.load_default(size=14)
    except TypeError:       # Pillow < 10.1
        font = ImageFont.load_default()
    pts = chart.points()
    if chart.band is not None:
        pts += [(p[0], v) for p in pts[:1] for v in chart.band[1:] if _positive(v)]
    xs = [p[0] for p in pts] or [1.0, 10.0]
    ys = [p[1] for p in pts] or [0.1, 1.0]
    xa, xb = _decades(min(xs), max(xs))
    ya, yb = _decades(min(ys), max(ys))

    def to_px(x: float, y: float) -> tuple[float, float]:
        px = left + (math.log10(x) - xa) / (xb - xa) * (width - left - right)
        py = height - bottom - (math.log10(y) - ya) / (yb - ya) * (height - top - bottom)
        return px, py

    x0, y0, x1, y1 = left, top, width - right, height - bottom
    if chart.band is not None and _positive(chart.band[2]):
        low = max(chart.band[1], 10 ** ya) if _positive(chart.band[1]) else 10 ** ya
        _, py_hi = to_px(10 ** xa, min(chart.band[2], 10 ** yb))
        _, py_lo = to_px(10 ** xa, low)
        ink.rectangle([x0, py_hi, x1, py_lo], fill=(222, 222, 222))
    for v in _ticks(xa, xb):
        px, _ = to_px(v, 10 ** ya)
        ink.line([px, y0, px, y1], fill=(235, 235, 235))
        ink.line([px, y1, px, y1 + 5], fill="black")
        ink.text((px, y1 + 8), _label(v), fill="black", font=font, anchor="mt")
    for v in _ticks(ya, yb):
        _, py = to_px(10 ** xa, v)
        ink.line([x0, py, x1, py], fill=(235, 235, 235))
        ink.line([x0 - 5, py, x0, py], fill="black")
        ink.text((x0 - 8, py), _label(v), fill="black", font=font, anchor="rm")
    ink.rectangle([x0, y0, x1, y1], outline="black")
    ink.text(((x0 + x1) / 2, 20), chart.title, fill="black", font=font, anchor="mm")
    ink.text(((x0 + x1) / 2, height - 25), chart.x_label, fill="black", font=font, anchor="mm")
    y_title = Image.new("RGB", (height - top - bottom, 20), "white")
    ImageDraw.Draw(y_title).text((y_title.width / 2, 10), chart.y_label, fill="black", font=font, anchor="mm")
    image.paste(y_title.rotate(90, expand=True), (10, top))

    legend_y = top
    for k, (label, line) in enumerate(chart.series.items()):
        colour = PALETTE[k % len(PALETTE)]
        line_px = [to_px(x, y) for x, y in line if _positive(x) and _positive(y)]
        if len(line_px) > 1:
            ink.line(line_px, fill=colour, width=2)
        for px, py in line_px:
            ink.ellipse([px - 3, py - 3, px + 3, py + 3], fill=colour)
        for (x, y), text in zip(line, chart.point_labels.get(label, [])):
            if _positive(x) and _positive(y):
                px, py = to_px(x, y)
                ink.text((px + 4, py + 4), text, fill=colour, font=font, anchor="lt")
        ink.line([x1 + 15, legend_y + 8, x1 + 40, legend_y + 8], fill=colour, width=3)
        ink.text((x1 + 46, legend_y + 8), label, fill="black", font=font, anchor="lm")
        legend_y += 22
    if chart.band is not None:
        ink.rectangle([x1 + 15, legend_y + 2, x1 + 40, legend_y + 14], fill=(222, 222, 222))
        ink.text((x1 + 46, legend_y + 8), chart.band[0], fill="black", font=font, anchor="lm")
        legend_y += 22
    for label, x, y in chart.markers:
        if _positive(x) and _positive(y):
            px, py = to_px(x, y)
            star = [(px + r * math.cos(math.pi / 2 + k * math.pi / 5), py - r * math.sin(math.pi / 2 + k * math.pi / 5))
                    for k, r in zip(range(10), [9, 4] * 5)]
            ink.polygon(star, fill="black")
            ink.text((px + 10, py - 10), label, fill="black", font=font, anchor="ls")
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    image.save(path)
