"""The hand-written SVG charts: valid XML, one scale on both axes where asked, log axes, escaped text."""

from __future__ import annotations

import math
import re
import xml.etree.ElementTree as ET

from service.svg import Axes, nice_ticks

NS = "{http://www.w3.org/2000/svg}"


def test_ticks_are_round_and_cover_the_range():
    assert nice_ticks(0.0, 1.0) == [0.0, 0.2, 0.4, 0.6, 0.8, 1.0]
    assert nice_ticks(-37.0, 112.0) == [0.0, 50.0, 100.0]
    assert nice_ticks(-3.2e-6, 4.1e-6) == [-2e-6, 0.0, 2e-6, 4e-6]
    assert nice_ticks(1.0, 1.0) == [1.0]


def test_an_equal_aspect_circle_is_round_and_a_circle_path_stays_on_it():
    ax = Axes(title="orbit", equal=True, width=400, height=300)
    theta = [2 * math.pi * k / 64 for k in range(65)]
    ax.line([30 * math.cos(t) for t in theta], [30 * math.sin(t) for t in theta])
    ax.circle(0.0, 0.0, 30.0)
    root = ET.fromstring(ax.svg())
    ellipse = root.find(f".//{NS}ellipse")
    assert float(ellipse.get("rx")) == float(ellipse.get("ry"))
    cx, cy, r = (float(ellipse.get(k)) for k in ("cx", "cy", "rx"))
    pts = [tuple(map(float, p.split(","))) for p in root.find(f".//{NS}polyline").get("points").split()]
    assert all(abs(math.hypot(x - cx, y - cy) - r) < 0.15 for x, y in pts)


def test_a_log_axis_has_decade_ticks_and_leaves_out_what_it_cannot_draw():
    ax = Axes(title="spectrum", log_y=True)
    ax.bars([1, 2, 3], [1e-3, 0.0, 10.0], width=0.4)
    svg = ax.svg()
    labels = re.findall(r'text-anchor="end">([^<]+)<', svg)
    assert {"0.001", "0.01", "0.1", "1", "10"} <= set(labels)
    assert svg.count("<rect") == 1 + 1 + 2  # clip path, frame, two bars (0 has no logarithm)


def test_titles_and_labels_are_escaped():
    ax = Axes(title="<script>alert(1)</script>", xlabel="a & b")
    ax.markers([0.0, float("nan")], [1.0, 2.0], label="x<y")
    svg = ax.svg()
    ET.fromstring(svg)
    assert "<script>" not in svg and "&lt;script&gt;" in svg and "x&lt;y" in svg
