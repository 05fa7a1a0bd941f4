"""Ground truth for the track model's tests: a TORCS track's axis curvature from its XML segment list.

Reads ``<datadir>/tracks/CATEGORY/NAME/NAME.xml``'s "Track Segments": ``str``
segments (``lg``) have curvature 0; ``lft`` / ``rgt`` turns (``arc`` degrees,
``radius``, optional ``end radius``) have 1/radius, the radius varying
linearly along a spiral, positive to the left. Only what the tests compare
against: never used by racer itself, which sees the track through SCR alone.
"""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np

_TAG = re.compile(r"<section\s+name=\"([^\"]*)\"\s*>|</section\s*>|<att(?:num|str)\s+([^>]*?)/>", re.S)
_ATTR = re.compile(r"(\w+)=\"([^\"]*)\"")
_FEET = 0.3048


def segments(xml: Path) -> tuple[dict[str, str], list[dict[str, str]]]:
    """The main track's own attributes and its segments in order, each as ``name -> val`` (metres, degrees)."""
    text = re.sub(r"<!--.*?-->", "", Path(xml).read_text(errors="replace"), flags=re.S)
    stack: list[str] = []
    main: dict[str, str] = {}
    out: list[dict[str, str]] = []
    for m in _TAG.finditer(text):
        if m.group(1) is not None:
            stack.append(m.group(1))
            if len(stack) >= 2 and stack[-2] == "Track Segments":
                out.append({})
            continue
        if m.group(0).startswith("</"):
            stack.pop()
            continue
        attrs = dict(_ATTR.findall(m.group(2)))
        value = attrs.get("val", "")
        if attrs.get("unit") == "ft":
            value = str(float(value) * _FEET)
        if len(stack) >= 2 and stack[-2] == "Track Segments":
            out[-1][attrs.get("name", "")] = value
        elif stack and stack[-1] == "Main Track":
            main[attrs.get("name", "")] = value
    return main, out


def curvature_profile(xml: Path, step: float = 0.5) -> tuple[np.ndarray, np.ndarray, float]:
    """(s, curvature, length): the axis curvature (1/m, + left) every ``step`` m, and the axis length."""
    main, segs = segments(xml)
    global_step = float(main.get("profil steps length", 0.0))
    pieces = []  # (length, curvature) of each constant-curvature piece, as TORCS's track4.cpp builds them
    for seg in segs:
        kind = seg.get("type")
        if kind == "str":
            pieces.append((float(seg["lg"]), 0.0))
            continue
        if kind not in ("lft", "rgt"):
            continue
        sign = 1.0 if kind == "lft" else -1.0
        r0 = float(seg["radius"])
        r1 = float(seg.get("end radius", r0))
        arc = math.radians(float(seg["arc"]))
        length = arc * (r0 + r1) / 2
        steps = int(float(seg.get("profil steps", 1)))
        if steps == 1:
            step_len = float(seg.get("profil steps length", global_step))
            steps = int(length / step_len) + 1 if step_len else 1
        if r1 == r0 or steps == 1:
            pieces.append((length, sign / r0))
            continue
        # a spiral: steps arcs of equal length whose radii step linearly from r0 to r1, turning by arc in all
        radii = r0 + (r1 - r0) / (steps - 1) * np.arange(steps)
        piece = arc / np.sum(1.0 / radii)
        pieces.extend((piece, sign / r) for r in radii)
    total = sum(p[0] for p in pieces)
    s = np.arange(0.0, total, step)
    kappa = np.zeros_like(s)
    start = 0.0
    for length, k in pieces:
        kappa[(s >= start) & (s < start + length)] = k
        start += length
    return s, kappa, total
