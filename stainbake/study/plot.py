"""Error-versus-time charts on log-log axes, drawn with matplotlib (the ``plot`` extra)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

from stainbake.errors import ConfigError


@dataclass
class Chart:
    """What to draw: ``series`` label -> [(x, y), ...] (lines with dots, ``point_labels`` label ->
    one text per point), ``markers`` (label, x, y) (stars), an optional horizontal ``band``
    (label, low, high) such as the noise floor.  Points that are not positive and finite are left
    out (log axes)."""

    title: str
    x_label: str
    y_label: str
    series: dict[str, list[tuple[float, float]]] = field(default_factory=dict)
    markers: list[tuple[str, float, float]] = field(default_factory=list)
    band: tuple[str, float, float] | None = None
    point_labels: dict[str, list[str]] = field(default_factory=dict)


def _positive(v) -> bool:
    return v is not None and math.isfinite(v) and v > 0


def require_matplotlib() -> None:
    """Raise ConfigError (before a long study starts) when matplotlib is not installed."""
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        raise ConfigError("stainbake bench accuracy draws its plot with matplotlib; "
                          "install it with `pip install -e .[plot]`") from None


def figure(chart: Chart):
    """A matplotlib Figure (Agg, not shown) of ``chart``; close it with ``plt.close(fig)``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(9, 6), dpi=110)
    for label, line in chart.series.items():
        pts = [(x, y) for x, y in line if _positive(x) and _positive(y)]
        if not pts:
            continue
        (drawn,) = ax.plot(*zip(*pts), "-o", label=label, markersize=4)
        for (x, y), text in zip(line, chart.point_labels.get(label, [])):
            if _positive(x) and _positive(y):
                ax.annotate(text, (x, y), textcoords="offset points", xytext=(3, -10), fontsize=7,
                            color=drawn.get_color())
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
    return fig


def draw(chart: Chart, path: Path) -> None:
    """Write ``chart`` as a PNG at ``path``."""
    fig = figure(chart)
    import matplotlib.pyplot as plt

    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
