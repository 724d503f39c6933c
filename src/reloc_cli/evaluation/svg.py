"""Small inline SVG charts for the HTML report.

The HTML report draws its figures itself, as SVG text, so that it needs no
optional package (matplotlib stays the ``plot`` extra) and stays one small
file whose figures a browser scales crisply. A Chart maps data to pixels
(optionally log-scaled in y, or with equal scales in x and y for scene views),
clips marks to its plot area and draws axes, ticks, labels and a legend;
FigureIds gives each chart of a page its unique id, axis_limits a padded range.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from html import escape

import numpy as np

PALETTE = ("#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#17becf", "#8c564b", "#e377c2")
"""Line colours of runs / series, in order."""

ERROR_COLOURS = ((0.0, (26, 152, 80)), (0.5, (254, 224, 139)), (1.0, (215, 48, 39)))
"""Green -> yellow -> red, for error_colour's position in [0, 1]."""


def colour(i: int) -> str:
    return PALETTE[i % len(PALETTE)]


def _num(v: float) -> str:
    return f"{v:.1f}".rstrip("0").rstrip(".") if math.isfinite(v) else "0"


def nice_ticks(lo: float, hi: float, count: int = 5) -> list[float]:
    """Round tick values covering [lo, hi], about ``count`` of them."""
    if not (math.isfinite(lo) and math.isfinite(hi)) or hi <= lo:
        return [lo] if math.isfinite(lo) else [0.0]
    raw = (hi - lo) / max(1, count)
    mag = 10.0 ** math.floor(math.log10(raw))
    step = next(m * mag for m in (1.0, 2.0, 2.5, 5.0, 10.0) if m * mag >= raw)
    first = math.ceil(lo / step - 1e-9) * step
    ticks = []
    v = first
    while v <= hi + 1e-9 * step:
        ticks.append(0.0 if abs(v) < 1e-12 * step else v)
        v += step
    return ticks


def tick_label(v: float) -> str:
    if v == 0:
        return "0"
    a = abs(v)
    if a >= 1e4 or a < 1e-3:
        return f"{v:.0e}".replace("e-0", "e-").replace("e+0", "e")
    return f"{v:.6g}"


def error_colour(position: float) -> str:
    """``position`` in [0, 1] (clipped) -> a hex colour on the green-yellow-red ramp."""
    p = min(1.0, max(0.0, position)) if math.isfinite(position) else 1.0
    for (p0, c0), (p1, c1) in itertools.pairwise(ERROR_COLOURS):
        if p <= p1:
            f = (p - p0) / (p1 - p0)
            rgb = [round(a + (b - a) * f) for a, b in zip(c0, c1, strict=True)]
            return "#{:02x}{:02x}{:02x}".format(*rgb)
    return "#{:02x}{:02x}{:02x}".format(*ERROR_COLOURS[-1][1])


def gradient_defs(gradient_id: str) -> str:
    stops = "".join(
        f'<stop offset="{p:g}" stop-color="{error_colour(p)}"/>' for p, _ in ERROR_COLOURS
    )
    return f'<linearGradient id="{gradient_id}">{stops}</linearGradient>'


class FigureIds:
    """Unique element ids within one page: ``ids("view-top")`` -> "view-top-1", then -2, ..."""

    def __init__(self) -> None:
        self.n = 0

    def __call__(self, stem: str) -> str:
        self.n += 1
        return f"{stem}-{self.n}"


def axis_limits(values: np.ndarray, pad: float = 0.12) -> tuple[float, float]:
    """An axis range over the finite values, padded by ``pad`` of their span (at least 0.5)."""
    v = values[np.isfinite(values)]
    if len(v) == 0:
        return (-1.0, 1.0)
    lo, hi = float(v.min()), float(v.max())
    span = max(hi - lo, 0.5)
    return lo - pad * span, hi + pad * span


@dataclass
class Chart:
    """One SVG figure with a rectangular plot area.

    x_range, y_range: data limits (y in data units also when ``log_y``: both > 0).
    equal_aspect: widen one range so that a metre is as long in x as in y (views).
    chart_id: unique in the page (clip path and gradient ids derive from it).
    """

    chart_id: str
    x_range: tuple[float, float]
    y_range: tuple[float, float]
    title: str = ""
    x_label: str = ""
    y_label: str = ""
    width: int = 460
    height: int = 300
    log_y: bool = False
    equal_aspect: bool = False
    margin: tuple[int, int, int, int] = (58, 14, 30, 44)  # left, right, top, bottom
    marks: list[str] = field(default_factory=list)
    overlay: list[str] = field(default_factory=list)
    legend_items: list[tuple[str, str, str]] = field(default_factory=list)

    def __post_init__(self) -> None:
        x0, x1 = _widen(*self.x_range)
        if self.log_y:
            y0, y1 = self.y_range
            y0 = y0 if y0 > 0 else 1e-6
            y1 = y1 if y1 > y0 else y0 * 10.0
            self.y_range = (y0, y1)
        else:
            self.y_range = _widen(*self.y_range)
        self.x_range = (x0, x1)
        if self.equal_aspect:
            (x0, x1), (y0, y1) = self.x_range, self.y_range
            sx = self.plot_w / (x1 - x0)
            sy = self.plot_h / (y1 - y0)
            s = min(sx, sy)
            cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
            hx, hy = self.plot_w / s / 2, self.plot_h / s / 2
            self.x_range = (cx - hx, cx + hx)
            self.y_range = (cy - hy, cy + hy)

    @property
    def plot_w(self) -> float:
        return self.width - self.margin[0] - self.margin[1]

    @property
    def plot_h(self) -> float:
        return self.height - self.margin[2] - self.margin[3]

    def px(self, x: np.ndarray | float) -> np.ndarray:
        x0, x1 = self.x_range
        return self.margin[0] + (np.asarray(x, dtype=float) - x0) / (x1 - x0) * self.plot_w

    def py(self, y: np.ndarray | float) -> np.ndarray:
        y0, y1 = self.y_range
        y = np.asarray(y, dtype=float)
        if self.log_y:
            with np.errstate(divide="ignore", invalid="ignore"):
                f = (np.log10(y) - math.log10(y0)) / (math.log10(y1) - math.log10(y0))
        else:
            f = (y - y0) / (y1 - y0)
        return self.margin[2] + (1.0 - f) * self.plot_h

    # ---- marks ---------------------------------------------------------------------
    def line(
        self,
        xs: Sequence[float],
        ys: Sequence[float],
        stroke: str,
        width: float = 1.6,
        dash: str | None = None,
        label: str | None = None,
        step: bool = False,
    ) -> None:
        """A polyline through the finite points (``step``: a staircase, as for a CDF)."""
        X, Y = self.px(xs), self.py(ys)
        keep = np.isfinite(X) & np.isfinite(Y)
        X, Y = X[keep], Y[keep]
        if len(X) == 0:
            return
        if step and len(X) > 1:
            X = np.repeat(X, 2)[1:]
            Y = np.repeat(Y, 2)[:-1]
        pts = " ".join(f"{_num(a)},{_num(b)}" for a, b in zip(X, Y, strict=True))
        dash_attr = f' stroke-dasharray="{dash}"' if dash else ""
        self.marks.append(
            f'<polyline fill="none" stroke="{stroke}" stroke-width="{width:g}"{dash_attr} '
            f'points="{pts}"/>'
        )
        if label is not None:
            self.legend_items.append((label, stroke, "dash" if dash else "line"))

    def points(
        self,
        xs: Sequence[float],
        ys: Sequence[float],
        fill: str | Sequence[str],
        r: float = 2.5,
        opacity: float = 1.0,
        stroke: str | None = None,
        titles: Sequence[str] | None = None,
        label: str | None = None,
        css_class: str = "",
    ) -> None:
        """Circles; ``fill`` one colour or one per point; ``titles`` become tooltips."""
        X, Y = self.px(xs), self.py(ys)
        fills = [fill] * len(X) if isinstance(fill, str) else list(fill)
        cls = f' class="{css_class}"' if css_class else ""
        stroke_attr = f' stroke="{stroke}" stroke-width="1"' if stroke else ""
        op = f' fill-opacity="{opacity:g}"' if opacity < 1.0 else ""
        out = []
        for i, (a, b) in enumerate(zip(X, Y, strict=True)):
            if not (np.isfinite(a) and np.isfinite(b)):
                continue
            circle = f'<circle cx="{_num(a)}" cy="{_num(b)}" r="{r:g}" fill="{fills[i]}"'
            if titles is not None:
                out.append(f"{circle}><title>{escape(titles[i])}</title></circle>")
            else:
                out.append(circle + "/>")
        self.marks.append(f"<g{cls}{stroke_attr}{op}>{''.join(out)}</g>")
        if label is not None:
            if fill == "none":
                self.legend_items.append((label, stroke or "#000", "hollow"))
            else:
                self.legend_items.append((label, fills[0] if fills else "#000", "dot"))

    def segments(
        self,
        x0: Sequence[float],
        y0: Sequence[float],
        x1: Sequence[float],
        y1: Sequence[float],
        strokes: Sequence[str],
        width: float = 1.4,
    ) -> None:
        A, B, C, D = self.px(x0), self.py(y0), self.px(x1), self.py(y1)
        out = [
            f'<line x1="{_num(a)}" y1="{_num(b)}" x2="{_num(c)}" y2="{_num(d)}" stroke="{s}"/>'
            for a, b, c, d, s in zip(A, B, C, D, strokes, strict=True)
            if np.isfinite([a, b, c, d]).all()
        ]
        self.marks.append(f'<g stroke-width="{width:g}">{"".join(out)}</g>')

    def crosses(self, xs: Sequence[float], ys: Sequence[float], stroke: str, size: float = 3.5,
                titles: Sequence[str] | None = None, label: str | None = None) -> None:  # fmt: skip
        X, Y = self.px(xs), self.py(ys)
        out = []
        for i, (a, b) in enumerate(zip(X, Y, strict=True)):
            if not (np.isfinite(a) and np.isfinite(b)):
                continue
            d = (
                f"M{_num(a - size)},{_num(b - size)}L{_num(a + size)},{_num(b + size)}"
                f"M{_num(a - size)},{_num(b + size)}L{_num(a + size)},{_num(b - size)}"
            )
            tip = f"<title>{escape(titles[i])}</title>" if titles is not None else ""
            out.append(f'<path d="{d}">{tip}</path>')
        self.marks.append(f'<g stroke="{stroke}" stroke-width="1.6" fill="none">{"".join(out)}</g>')
        if label is not None:
            self.legend_items.append((label, stroke, "cross"))

    def vline(self, x: float, stroke: str = "#999", dash: str = "4 3") -> None:
        X = float(self.px(x))
        top, bottom = self.margin[2], self.margin[2] + self.plot_h
        self.marks.append(
            f'<line x1="{_num(X)}" y1="{top}" x2="{_num(X)}" y2="{_num(bottom)}" '
            f'stroke="{stroke}" stroke-dasharray="{dash}" stroke-width="1"/>'
        )

    def colour_bar(self, low: str, high: str) -> None:
        """A green-yellow-red bar in the top-right corner, labelled at both ends."""
        w, h = 130, 8
        x = self.width - self.margin[1] - w - 6
        y = self.margin[2] + 4
        gid = f"{self.chart_id}-ramp"
        self.overlay.append(
            f"<defs>{gradient_defs(gid)}</defs>"
            f'<rect x="{x}" y="{y}" width="{w}" height="{h}" fill="url(#{gid})" stroke="#666" '
            'stroke-width="0.5"/>'
            f'<text x="{x}" y="{y + h + 10}" font-size="9">{escape(low)}</text>'
            f'<text x="{x + w}" y="{y + h + 10}" font-size="9" text-anchor="end">{escape(high)}</text>'
        )

    # ---- frame ---------------------------------------------------------------------
    def _axes(self) -> str:
        left, top = self.margin[0], self.margin[2]
        right, bottom = left + self.plot_w, top + self.plot_h
        out = [
            f'<rect x="{left}" y="{top}" width="{_num(self.plot_w)}" height="{_num(self.plot_h)}" '
            'fill="#fff" stroke="#888" stroke-width="1"/>'
        ]
        for v in nice_ticks(*self.x_range, count=max(3, int(self.plot_w // 70))):
            X = float(self.px(v))
            out.append(
                f'<line x1="{_num(X)}" y1="{top}" x2="{_num(X)}" y2="{_num(bottom)}" '
                'stroke="#eee"/>'
                f'<text x="{_num(X)}" y="{_num(bottom + 14)}" text-anchor="middle">'
                f"{tick_label(v)}</text>"
            )
        for v in self._y_ticks():
            Y = float(self.py(v))
            out.append(
                f'<line x1="{left}" y1="{_num(Y)}" x2="{_num(right)}" y2="{_num(Y)}" '
                'stroke="#eee"/>'
                f'<text x="{left - 4}" y="{_num(Y + 3.5)}" text-anchor="end">{tick_label(v)}</text>'
            )
        if self.x_label:
            out.append(
                f'<text x="{_num(left + self.plot_w / 2)}" y="{self.height - 8}" '
                f'text-anchor="middle">{escape(self.x_label)}</text>'
            )
        if self.y_label:
            cy = top + self.plot_h / 2
            out.append(
                f'<text x="13" y="{_num(cy)}" text-anchor="middle" '
                f'transform="rotate(-90 13 {_num(cy)})">{escape(self.y_label)}</text>'
            )
        if self.title:
            out.append(
                f'<text x="{left}" y="{top - 10}" font-weight="bold" font-size="12">'
                f"{escape(self.title)}</text>"
            )
        return "".join(out)

    def _y_ticks(self) -> list[float]:
        y0, y1 = self.y_range
        if not self.log_y:
            return nice_ticks(y0, y1, count=max(3, int(self.plot_h // 50)))
        lo, hi = math.floor(math.log10(y0)), math.ceil(math.log10(y1))
        decades = list(range(lo, hi + 1))
        stride = max(1, math.ceil(len(decades) / 6))
        ticks = [10.0**d for d in decades[::stride] if y0 <= 10.0**d <= y1 * (1 + 1e-9)]
        if len(ticks) < 2:  # less than a decade: 1, 2 and 5 times the powers of ten
            ticks = [m * 10.0**d for d in decades for m in (1.0, 2.0, 5.0)]
            ticks = [t for t in ticks if y0 <= t <= y1 * (1 + 1e-9)]
        return ticks

    def _legend(self) -> str:
        if not self.legend_items:
            return ""
        out = []
        x = self.margin[0] + 8
        y = self.margin[2] + 12
        for i, (label, stroke, kind) in enumerate(self.legend_items):
            yy = y + 14 * i
            if kind in ("line", "dash"):
                dash = ' stroke-dasharray="4 3"' if kind == "dash" else ""
                mark = (
                    f'<line x1="{x}" y1="{yy - 4}" x2="{x + 16}" y2="{yy - 4}" stroke="{stroke}" '
                    f'stroke-width="2"{dash}/>'
                )
            elif kind == "cross":
                mark = (
                    f'<path d="M{x + 5},{yy - 8}L{x + 11},{yy - 1}M{x + 5},{yy - 1}L{x + 11},{yy - 8}" '
                    f'stroke="{stroke}" stroke-width="1.6"/>'
                )
            elif kind == "hollow":
                mark = f'<circle cx="{x + 8}" cy="{yy - 4}" r="3.5" fill="none" stroke="{stroke}"/>'
            else:
                mark = f'<circle cx="{x + 8}" cy="{yy - 4}" r="3.5" fill="{stroke}"/>'
            out.append(f'{mark}<text x="{x + 22}" y="{yy}">{escape(label)}</text>')
        h = 14 * len(self.legend_items) + 6
        w = 30 + 6.2 * max(len(label) for label, _, _ in self.legend_items)
        box = (
            f'<rect x="{x - 4}" y="{y - 13}" width="{_num(w)}" height="{h}" fill="#fff" '
            'fill-opacity="0.85" stroke="#ccc"/>'
        )
        return box + "".join(out)

    def render(self, figure: str = "", aria: str = "") -> str:
        """The ``<svg>`` element; ``figure`` becomes its ``data-figure`` attribute."""
        clip = f"{self.chart_id}-clip"
        left, top = self.margin[0], self.margin[2]
        data = f' data-figure="{escape(figure)}"' if figure else ""
        label = escape(aria or self.title or figure)
        return (
            f'<svg xmlns="http://www.w3.org/2000/svg" viewBox="0 0 {self.width} {self.height}" '
            f'width="{self.width}" height="{self.height}" role="img" aria-label="{label}"{data} '
            'font-family="sans-serif" font-size="10.5">'
            f'<defs><clipPath id="{clip}"><rect x="{left}" y="{top}" '
            f'width="{_num(self.plot_w)}" height="{_num(self.plot_h)}"/></clipPath></defs>'
            f"{self._axes()}"
            f'<g clip-path="url(#{clip})">{"".join(self.marks)}</g>'
            f"{self._legend()}{''.join(self.overlay)}</svg>"
        )


def _widen(lo: float, hi: float) -> tuple[float, float]:
    """A usable range: finite, with hi > lo (a single value gets +-0.5, or +-5 %)."""
    if not (math.isfinite(lo) and math.isfinite(hi)):
        return (0.0, 1.0)
    if hi - lo <= 1e-12 * max(1.0, abs(lo), abs(hi)):
        pad = 0.05 * abs(lo) if lo else 0.5
        return (lo - pad, hi + pad)
    return (lo, hi)
