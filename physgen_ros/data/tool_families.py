"""Builders of the procedural tool families: screwdrivers, hammers, utensils, clamps.

Same contract as ``families`` (``(mesh, face_parts, params, appearance)``, +z the main axis,
YCB-like sizes: tools 15–25 cm long), from manifold booleans of revolved, extruded and hulled
parts.
"""

from __future__ import annotations

import manifold3d as mf
import numpy as np

from physgen_ros.data.appearance import random_color
from physgen_ros.data.families import METAL, Built, _finish, _u
from physgen_ros.data.primitives import assemble, revolve


def build_screwdriver(rng: np.random.Generator) -> Built:
    """Screwdriver: bulged (optionally fluted) handle, ferrule, shaft, flat or Phillips tip."""
    hl, hr = _u(rng, 0.07, 0.11), _u(rng, 0.010, 0.017)
    sl, sr = _u(rng, 0.05, 0.11), _u(rng, 0.0025, 0.0045)
    segs = int(rng.choice([6, 8, 48]))  # few segments = fluted/hex handle
    z = np.linspace(0.0, hl, 16)
    r = hr * (0.8 + 0.2 * np.sin(np.pi * z / hl))
    r[0] *= 0.7
    handle = revolve(np.concatenate([[[0.0, 0.0]], np.stack([r, z], 1), [[0.0, hl]]]), segs)
    ferrule = mf.Manifold.cylinder(0.012, 0.55 * hr, 2 * sr, 32).translate([0, 0, hl - 0.002])
    shaft = mf.Manifold.cylinder(sl, sr, sr, 24).translate([0, 0, hl + 0.008])
    top = hl + 0.008 + sl
    flat_tip = rng.random() < 0.5
    if flat_tip:
        tip = mf.Manifold.cube([3.2 * sr, 0.9 * sr, 0.012], True).translate([0, 0, top])
    else:
        tip = mf.Manifold.cylinder(0.01, sr, 0.3 * sr, 4).translate([0, 0, top - 0.001])
    colors = np.stack([random_color(rng), np.array(METAL)])
    mesh, parts = assemble([(handle, 0, "+"), (ferrule, 1, "+"), (shaft, 1, "+"), (tip, 1, "+")])
    params = {
        "handle_length": hl,
        "handle_radius": hr,
        "shaft_length": sl,
        "shaft_radius": sr,
        "flutes": segs,
        "flat_tip": flat_tip,
    }
    return _finish(
        mesh,
        parts,
        params,
        rng,
        ("plain", "stripes", "noise"),
        2,
        pattern_parts=(0,),
        part_colors=colors,
    )


def build_hammer(rng: np.random.Generator) -> Built:
    """Hammer: elliptic handle along z, a metal head along x with a tapered claw or peen."""
    hl = _u(rng, 0.16, 0.21)
    a = _u(rng, 0.010, 0.016)
    b = a * _u(rng, 0.6, 0.9)
    handle = mf.Manifold.cylinder(hl, 1.0, _u(rng, 0.8, 1.0), 32).scale([a, b, 1.0])
    head_l, s = _u(rng, 0.07, 0.12), _u(rng, 0.018, 0.03)
    face = mf.Manifold.cylinder(0.5 * head_l, 0.5 * s, 0.5 * s, 32).rotate([0.0, 90.0, 0.0])
    claw = mf.Manifold.batch_hull(
        [
            mf.Manifold.cube([0.002, s, s], True),
            mf.Manifold.cube([0.002, 0.6 * s, 0.25 * s], True).translate(
                [-0.5 * head_l, 0, -0.3 * s]
            ),
        ]
    )
    head = (face + claw).translate([0, 0, hl - 0.4 * s])
    colors = np.stack([random_color(rng, value=(0.3, 0.9)), np.array(METAL) * _u(rng, 0.5, 1.0)])
    mesh, parts = assemble([(handle, 0, "+"), (head, 1, "+")])
    params = {"handle_length": hl, "handle_axes": [a, b], "head_length": head_l, "head_size": s}
    return _finish(
        mesh,
        parts,
        params,
        rng,
        ("plain", "stripes", "noise"),
        2,
        pattern_parts=(0,),
        part_colors=colors,
    )


def _slab(outline: np.ndarray, thickness: float) -> mf.Manifold:
    """Flat part: a 2D outline in (x, z) [m] extruded ±thickness/2 along y."""
    p = np.asarray(outline, dtype=np.float64)
    if np.sum(p[:, 0] * np.roll(p[:, 1], -1) - np.roll(p[:, 0], -1) * p[:, 1]) < 0:
        p = p[::-1]  # counter-clockwise, as manifold's Positive fill rule wants
    cs = mf.CrossSection([np.ascontiguousarray(p)])
    # extrude goes along +z from the (x, y) plane: map (x, y, z) → (x, −z, y) afterwards.
    return mf.Manifold.extrude(cs, thickness).translate([0, 0, -0.5 * thickness]).rotate([90, 0, 0])


def build_utensil(rng: np.random.Generator) -> Built:
    """Spoon, knife or fork: a flat handle and a head (concave spoon bowl, blade, or tines)."""
    kind = str(rng.choice(["spoon", "knife", "fork"]))
    hl, hw, th = _u(rng, 0.08, 0.12), _u(rng, 0.010, 0.02), _u(rng, 0.002, 0.004)
    handle = _slab(
        np.array(
            [
                (-0.5 * hw * 0.7, 0),
                (0.5 * hw * 0.7, 0),
                (0.5 * hw, 0.8 * hl),
                (0.25 * hw, hl + 0.005),
                (-0.25 * hw, hl + 0.005),
                (-0.5 * hw, 0.8 * hl),
            ]
        ),
        th,
    )
    hd = _u(rng, 0.05, 0.085)
    if kind == "spoon":
        w = _u(rng, 0.03, 0.045)
        depth = _u(rng, 0.006, 0.01)
        # Lower half of an ellipsoid minus a raised copy: a shallow dish open towards +y.
        outer = mf.Manifold.sphere(1.0, 48).scale([0.5 * w, depth, 0.5 * hd])
        inner = mf.Manifold.sphere(1.0, 48).scale([0.5 * w - th, depth, 0.5 * hd - th])
        dish = (outer - inner.translate([0, th, 0])).trim_by_plane([0, -1, 0], -0.2 * depth)
        head = dish.translate([0, 0, hl + 0.5 * hd - 0.003])
    elif kind == "knife":
        w = _u(rng, 0.014, 0.025)
        tip = np.linspace(0, 1, 8)
        edge = [(-0.5 * w + w * t**2, hl + hd * t) for t in tip]  # curved edge to the point
        head = _slab(np.array([(0.5 * w, hl), (0.5 * w, hl + 0.9 * hd), *edge[::-1]]), 0.6 * th)
    else:
        w = _u(rng, 0.02, 0.03)
        n_tines = int(rng.integers(3, 5))
        head = _slab(
            np.array(
                [
                    (-0.35 * hw, hl),
                    (0.35 * hw, hl),
                    (0.5 * w, hl + 0.35 * hd),
                    (-0.5 * w, hl + 0.35 * hd),
                ]
            ),
            th,
        )
        tine_w = 0.6 * w / n_tines
        for x in np.linspace(-0.5 * w + 0.5 * tine_w, 0.5 * w - 0.5 * tine_w, n_tines):
            head = head + mf.Manifold.cube([tine_w, th, 0.65 * hd + 0.002], True).translate(
                [x, 0, hl + 0.35 * hd + 0.325 * hd - 0.001]
            )
    same = rng.random() < 0.6
    c0 = np.array(METAL) * _u(rng, 0.8, 1.0) if same else random_color(rng)
    colors = np.stack([c0, np.array(METAL)])
    mesh, parts = assemble([(handle, 0, "+"), (head, 1, "+")])
    params = {
        "kind": kind,
        "handle_length": hl,
        "handle_width": hw,
        "thickness": th,
        "head_length": hd,
        "head_width": w,
    }
    return _finish(
        mesh,
        parts,
        params,
        rng,
        ("plain", "stripes", "noise"),
        2,
        pattern_parts=(0,),
        part_colors=colors,
    )


def build_clamp(rng: np.random.Generator) -> Built:
    """C-clamp (frame, screw, T-bar, pad) or spring clamp (two crossed levers with jaws)."""
    kind = str(rng.choice(["c_clamp", "spring"]))
    if kind == "c_clamp":
        hgt, throat = _u(rng, 0.08, 0.16), _u(rng, 0.035, 0.07)
        bar, th = _u(rng, 0.01, 0.018), _u(rng, 0.008, 0.015)
        outer = np.array(
            [
                (0, 0),
                (throat + bar, 0),
                (throat + bar, bar),
                (bar, bar),
                (bar, hgt - bar),
                (throat + bar, hgt - bar),
                (throat + bar, hgt),
                (0, hgt),
            ]
        )
        frame = _slab(outer, th)
        sr = _u(rng, 0.003, 0.005)
        x = throat + 0.5 * bar
        screw = mf.Manifold.cylinder(hgt * 0.7, sr, sr, 24).translate([x, 0, -0.25 * hgt])
        tbar = mf.Manifold.cylinder(0.05, 0.6 * sr, 0.6 * sr, 16, True).rotate([90, 0, 0])
        tbar = tbar.translate([x, 0, -0.25 * hgt + 0.004])
        pad = mf.Manifold.cylinder(0.004, 2.5 * sr, 2.5 * sr, 24).translate([x, 0, 0.45 * hgt])
        pieces = [(frame, 0, "+"), (screw, 1, "+"), (tbar, 1, "+"), (pad, 1, "+")]
        params = {"kind": kind, "height": hgt, "throat": throat, "bar": bar, "thickness": th}
    else:
        ll, w, th = _u(rng, 0.09, 0.2), _u(rng, 0.012, 0.022), _u(rng, 0.006, 0.012)
        ang = _u(rng, 8.0, 20.0)
        lever = mf.Manifold.cube([w, th, ll], True).translate([0, 0, 0.5 * ll])
        jaw = mf.Manifold.cube([1.3 * w, 2.5 * th, 0.2 * ll], True).translate([0, 0, 0.1 * ll])
        a = (lever + jaw).rotate([0, ang, 0]).translate([0, 0.6 * th, 0])
        b = (lever + jaw).rotate([0, -ang, 0]).translate([0, -0.6 * th, 0])
        pivot = mf.Manifold.cylinder(3.2 * th, 0.35 * w, 0.35 * w, 24, True).rotate([90, 0, 0])
        pieces = [(a, 0, "+"), (b, 0, "+"), (pivot.translate([0, 0, 0.25 * ll]), 1, "+")]
        params = {"kind": kind, "lever_length": ll, "width": w, "thickness": th, "angle_deg": ang}
    colors = np.stack([random_color(rng), np.array(METAL)])
    mesh, parts = assemble(pieces)
    return _finish(
        mesh,
        parts,
        params,
        rng,
        ("plain", "stripes", "noise"),
        2,
        pattern_parts=(0,),
        part_colors=colors,
    )
