"""A small SVG chart writer for the report's engineering plots: axes with ticks, lines, markers, bands, circles.

Written by hand rather than with matplotlib because these plots are simple and many: a chart here is a few
hundred microseconds of string building, where a matplotlib figure costs tens of milliseconds to draw and
its import a second in a fresh worker. Every text is escaped; every number is finite or left out.
Coordinates are data units; ``equal=True`` keeps one scale on both axes (orbits, centrelines, polar plots).
"""

from __future__ import annotations

import html
import math
from collections.abc import Sequence
from datetime import UTC, datetime

__all__ = ["COLORS", "Axes", "nice_ticks"]

COLORS = ("#1f77b4", "#d62728", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b", "#17becf", "#7f7f7f")
MARGIN = {"left": 58, "right": 12, "top": 26, "bottom": 40}


def nice_ticks(lo: float, hi: float, count: int = 5) -> list[float]:
    """About ``count`` round tick values (1, 2, 5 x 10^n steps) covering [lo, hi]."""
    if not (math.isfinite(lo) and math.isfinite(hi)) or hi <= lo:
        return [lo] if math.isfinite(lo) else []
    raw = (hi - lo) / max(count, 1)
    mag = 10 ** math.floor(math.log10(raw))
    step = next(m * mag for m in (1, 2, 5, 10) if m * mag >= raw)
    first = math.ceil(lo / step - 1e-9)
    last = math.floor(hi / step + 1e-9)
    digits = max(0, -math.floor(math.log10(step)))
    return [round(k * step, digits) + 0.0 for k in range(first, last + 1)]


def _fmt(v: float) -> str:
    return f"{v:.4g}"


def _finite(xs: Sequence[float | None], ys: Sequence[float | None]) -> list[tuple[float, float]]:
    return [(float(x), float(y)) for x, y in zip(xs, ys, strict=False)
            if x is not None and y is not None and math.isfinite(x) and math.isfinite(y)]


class Axes:
    """One chart: call the drawing methods in order, then `svg()`."""

    def __init__(self, *, title: str, xlabel: str = "", ylabel: str = "", width: int = 360, height: int = 300,
                 equal: bool = False, time_axis: bool = False, log_y: bool = False, plot_id: str | None = None) -> None:
        self.title, self.xlabel, self.ylabel = title, xlabel, ylabel
        self.width, self.height, self.equal, self.time_axis = width, height, equal, time_axis
        self.log_y = log_y
        """y values are drawn on a log10 scale (values <= 0 are left out); ticks at the decades."""
        self.plot_id = plot_id
        self._items: list[tuple[str, tuple, dict]] = []
        self._x: list[float] = []
        self._y: list[float] = []
        self._legend: list[tuple[str, str]] = []
        self.notes: list[str] = []

    def _ty(self, ys: Sequence[float | None]) -> list[float | None]:
        if not self.log_y:
            return list(ys)
        return [math.log10(y) if y is not None and math.isfinite(y) and y > 0 else None for y in ys]

    def bars(self, xs: Sequence[float], heights: Sequence[float | None], *, width: float, color: str = COLORS[0],
             label: str | None = None) -> None:
        """Bars of ``width`` (data units) centred on ``xs``, from the bottom of the plot to ``heights``."""
        pts = _finite(xs, self._ty(heights))
        if pts:
            self._extent([(x - width / 2, y) for x, y in pts] + [(x + width / 2, y) for x, y in pts])
            self._items.append(("bars", (pts, width), {"color": color}))
            if label:
                self._legend.append((label, color))

    # --- drawing (recorded, placed once the ranges are known) ---
    def _extent(self, pts: list[tuple[float, float]]) -> None:
        self._x += [p[0] for p in pts]
        self._y += [p[1] for p in pts]

    def line(self, xs: Sequence[float | None], ys: Sequence[float | None], *, color: str = COLORS[0],
             width: float = 1.3, dash: str | None = None, label: str | None = None, closed: bool = False) -> None:
        pts = _finite(xs, self._ty(ys))
        if pts:
            self._extent(pts)
            self._items.append(("line", (pts,), {"color": color, "width": width, "dash": dash, "closed": closed}))
            if label:
                self._legend.append((label, color))

    def markers(self, xs: Sequence[float | None], ys: Sequence[float | None], *, color: str = COLORS[0],
                r: float = 3.0, label: str | None = None, filled: bool = True) -> None:
        pts = _finite(xs, self._ty(ys))
        if pts:
            self._extent(pts)
            self._items.append(("markers", (pts,), {"color": color, "r": r, "filled": filled}))
            if label:
                self._legend.append((label, color))

    def band(self, xs: Sequence[float | None], lo: Sequence[float | None], hi: Sequence[float | None], *,
             color: str = COLORS[0], label: str | None = None) -> None:
        low, high = _finite(xs, self._ty(lo)), _finite(xs, self._ty(hi))
        if low and len(low) == len(high):
            self._extent(low + high)
            self._items.append(("band", (low, high), {"color": color}))
            if label:
                self._legend.append((label, color))

    def circle(self, cx: float, cy: float, r: float, *, color: str = "#555", dash: str | None = "4 3",
               label: str | None = None) -> None:
        if all(math.isfinite(v) for v in (cx, cy, r)) and r > 0:
            self._extent([(cx - r, cy - r), (cx + r, cy + r)])
            self._items.append(("circle", (cx, cy, r), {"color": color, "dash": dash}))
            if label:
                self._legend.append((label, color))

    def hline(self, y: float, *, color: str = "#888", dash: str | None = "5 3", label: str | None = None) -> None:
        (ty,) = self._ty([y])
        if ty is not None and math.isfinite(ty):
            y = ty
            self._y.append(y)
            self._items.append(("hline", (y,), {"color": color, "dash": dash, "label": label}))

    def note(self, text: str) -> None:
        """A line of text under the title (what the plot states: whirl direction, referenced or not)."""
        self.notes.append(text)

    # --- output ---
    def _ranges(self) -> tuple[float, float, float, float]:
        def span(vals: list[float]) -> tuple[float, float]:
            if not vals:
                return 0.0, 1.0
            lo, hi = min(vals), max(vals)
            if hi - lo <= 1e-15 * max(abs(lo), abs(hi), 1e-300):
                pad = abs(lo) * 0.1 or 1.0
                return lo - pad, hi + pad
            pad = 0.05 * (hi - lo)
            return lo - pad, hi + pad

        x0, x1 = span(self._x)
        y0, y1 = span(self._y)
        if self.equal:
            pw, ph = self._plot_size()
            scale = max((x1 - x0) / pw, (y1 - y0) / ph)
            cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
            x0, x1 = cx - scale * pw / 2, cx + scale * pw / 2
            y0, y1 = cy - scale * ph / 2, cy + scale * ph / 2
        return x0, x1, y0, y1

    def _plot_size(self) -> tuple[float, float]:
        top = MARGIN["top"] + 13 * len(self.notes)
        return (self.width - MARGIN["left"] - MARGIN["right"], self.height - top - MARGIN["bottom"])

    def svg(self) -> str:
        x0, x1, y0, y1 = self._ranges()
        pw, ph = self._plot_size()
        left, top = MARGIN["left"], MARGIN["top"] + 13 * len(self.notes)

        def px(x: float) -> float:
            return left + (x - x0) / (x1 - x0) * pw

        def py(y: float) -> float:
            return top + ph - (y - y0) / (y1 - y0) * ph

        def path(pts: list[tuple[float, float]]) -> str:
            return " ".join(f"{px(x):.1f},{py(y):.1f}" for x, y in pts)

        e = html.escape
        ident = f' id="{e(self.plot_id)}"' if self.plot_id else ""
        out = [f'<svg xmlns="http://www.w3.org/2000/svg"{ident} class="plot" width="{self.width}" '
               f'height="{self.height}" viewBox="0 0 {self.width} {self.height}" font-family="sans-serif" '
               f'font-size="10"><title>{e(self.title)}</title>',
               f'<text x="{self.width / 2:.0f}" y="14" text-anchor="middle" font-size="11" font-weight="bold">'
               f'{e(self.title)}</text>']
        for k, text in enumerate(self.notes):
            out.append(f'<text class="note" x="{self.width / 2:.0f}" y="{27 + 13 * k}" text-anchor="middle">'
                       f'{e(text)}</text>')
        clip = f"clip{id(self) & 0xFFFFFF:x}"
        out.append(f'<defs><clipPath id="{clip}"><rect x="{left}" y="{top}" width="{pw}" height="{ph}"/></clipPath>'
                   '</defs>')
        out.append(f'<rect x="{left}" y="{top}" width="{pw}" height="{ph}" fill="none" stroke="#999"/>')
        for t in nice_ticks(x0, x1):
            label = datetime.fromtimestamp(t, UTC).strftime("%m-%d %H:%M") if self.time_axis else _fmt(t)
            out.append(f'<line x1="{px(t):.1f}" y1="{top}" x2="{px(t):.1f}" y2="{top + ph}" stroke="#eee"/>'
                       f'<text x="{px(t):.1f}" y="{top + ph + 12}" text-anchor="middle">{e(label)}</text>')
        yticks = [float(t) for t in range(math.ceil(y0), math.floor(y1) + 1)] if self.log_y else nice_ticks(y0, y1)
        for t in yticks:
            label = f"{10 ** t:g}" if self.log_y else _fmt(t)
            out.append(f'<line x1="{left}" y1="{py(t):.1f}" x2="{left + pw}" y2="{py(t):.1f}" stroke="#eee"/>'
                       f'<text x="{left - 4}" y="{py(t) + 3:.1f}" text-anchor="end">{e(label)}</text>')
        out.append(f'<text x="{left + pw / 2:.0f}" y="{self.height - 6}" text-anchor="middle">{e(self.xlabel)}</text>')
        out.append(f'<text transform="translate(12,{top + ph / 2:.0f}) rotate(-90)" text-anchor="middle">'
                   f'{e(self.ylabel)}</text>')
        out.append(f'<g clip-path="url(#{clip})">')
        for kind, args, kw in self._items:
            dash = f' stroke-dasharray="{kw["dash"]}"' if kw.get("dash") else ""
            if kind == "line":
                tag = "polygon" if kw["closed"] else "polyline"
                out.append(f'<{tag} points="{path(args[0])}" fill="none" stroke="{kw["color"]}" '
                           f'stroke-width="{kw["width"]}"{dash}/>')
            elif kind == "markers":
                fill = kw["color"] if kw["filled"] else "none"
                out.extend(f'<circle cx="{px(x):.1f}" cy="{py(y):.1f}" r="{kw["r"]}" fill="{fill}" '
                           f'stroke="{kw["color"]}"/>' for x, y in args[0])
            elif kind == "bars":
                pts, w = args
                for x, y in pts:
                    x_left, x_right = px(x - w / 2), px(x + w / 2)
                    out.append(f'<rect x="{x_left:.1f}" y="{py(y):.1f}" width="{max(x_right - x_left, 0.5):.1f}" '
                               f'height="{max(top + ph - py(y), 0):.1f}" fill="{kw["color"]}"/>')
            elif kind == "band":
                low, high = args
                out.append(f'<polygon points="{path(low + high[::-1])}" fill="{kw["color"]}" fill-opacity="0.18" '
                           'stroke="none"/>')
            elif kind == "circle":
                cx, cy, r = args
                out.append(f'<ellipse cx="{px(cx):.1f}" cy="{py(cy):.1f}" rx="{r / (x1 - x0) * pw:.1f}" '
                           f'ry="{r / (y1 - y0) * ph:.1f}" fill="none" stroke="{kw["color"]}"{dash}/>')
            elif kind == "hline":
                (y,) = args
                out.append(f'<line x1="{left}" y1="{py(y):.1f}" x2="{left + pw}" y2="{py(y):.1f}" '
                           f'stroke="{kw["color"]}"{dash}/>')
                if kw["label"]:
                    out.append(f'<text x="{left + pw - 3}" y="{py(y) - 2:.1f}" text-anchor="end" '
                               f'fill="{kw["color"]}">{e(kw["label"])}</text>')
        out.append("</g>")
        for k, (label, color) in enumerate(self._legend):
            y = top + 10 + 12 * k
            out.append(f'<rect x="{left + 6}" y="{y - 7}" width="9" height="3" fill="{color}"/>'
                       f'<text x="{left + 19}" y="{y}">{e(label)}</text>')
        out.append("</svg>")
        return "".join(out)
