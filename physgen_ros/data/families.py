"""Builders of the procedural object families (see ``shapes.FAMILIES``; the tools are in
``tool_families``).

Each builder takes a numpy Generator and returns ``(mesh, face_parts, params, appearance)``:
a watertight mesh [m] with +z its main axis (not yet centred: ``shapes.make_object`` centres
it), a part index per face, the sampled parameters (JSON-friendly floats [m] and [rad]), and an
Appearance. Size ranges follow the YCB objects the paper tests on (002–052: cans 3–14 cm tall,
boxes up to ~20 cm, bottles to 25 cm, fruit 3–10 cm, tools 15–25 cm long).
"""

from __future__ import annotations

import manifold3d as mf
import numpy as np
import trimesh

from physgen_ros.data.appearance import Appearance, random_appearance, random_color
from physgen_ros.data.primitives import (
    assemble,
    revolve,
    star_mesh,
    superquadric_radius,
    to_manifold,
)

Built = tuple[trimesh.Trimesh, np.ndarray, dict, Appearance]
METAL = (0.72, 0.72, 0.75)


def _u(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(rng.uniform(lo, hi))


def _finish(
    mesh,
    parts,
    params,
    rng,
    patterns,
    n_parts,
    pattern_parts=(),
    part_colors=None,
    axis=(0.0, 0.0, 1.0),
) -> Built:
    """Attach a random appearance scaled to the object's size."""
    app = random_appearance(
        rng,
        n_parts,
        parts,
        patterns,
        float(mesh.extents.max()),
        axis=axis,
        part_colors=part_colors,
        pattern_parts=pattern_parts,
    )
    return mesh, parts, params, app


# ----------------------------------------------------------------- revolved containers
def build_can(rng: np.random.Generator) -> Built:
    """Cylindrical can with rolled rims, inset lids and optional ribs (tuna to chef cans)."""
    r, h = _u(rng, 0.025, 0.055), _u(rng, 0.035, 0.15)
    lip, inset = _u(rng, 0.002, 0.005), _u(rng, 0.001, 0.003)
    n_ribs = min(int(rng.integers(0, 6)), int(0.5 * h / 0.006) + 1)
    z_ribs = np.linspace(0.25 * h, 0.75 * h, n_ribs) if n_ribs else np.zeros(0)
    side = [(r, lip)]
    for z in z_ribs:  # a 1 mm groove per rib
        side += [(r, z - 0.002), (r - 0.001, z - 0.001), (r - 0.001, z + 0.001), (r, z + 0.002)]
    side.append((r, h - lip))
    prof = np.array([(0, 0), (r - inset, 0), *side, (r - inset, h), (0, h)], dtype=float)
    mesh, parts = assemble([(revolve(prof, 64), 0, "+")])
    params = {"radius": r, "height": h, "rim": lip, "ribs": n_ribs}
    return _finish(mesh, parts, params, rng, ("label", "stripes", "plain", "noise"), 1)


def build_bottle(rng: np.random.Generator) -> Built:
    """Bottle: body, smooth shoulder, neck and a cap; optionally flattened (mustard, bleach)."""
    height, radius = _u(rng, 0.10, 0.24), _u(rng, 0.022, 0.05)
    neck_r = max(0.008, radius * _u(rng, 0.25, 0.55))
    cap_h = _u(rng, 0.012, 0.03)
    body_h = height * _u(rng, 0.45, 0.7)
    shoulder_h = (height - cap_h - body_h) * _u(rng, 0.4, 0.8)
    neck_top = height - cap_h
    s = np.linspace(0.0, 1.0, 12)[1:]  # cosine shoulder from the body radius to the neck
    shoulder = [
        (neck_r + (radius - neck_r) * 0.5 * (1 + np.cos(np.pi * t)), body_h + t * shoulder_h)
        for t in s
    ]
    bevel = min(0.004, 0.2 * radius)
    prof = np.array(
        [
            (0, 0),
            (radius - bevel, 0),
            (radius, bevel),
            (radius, body_h),
            *shoulder,
            (neck_r, neck_top + 0.002),
            (0, neck_top + 0.002),
        ]
    )
    cap_r = neck_r + _u(rng, 0.001, 0.004)
    cap = mf.Manifold.cylinder(cap_h, cap_r, cap_r * _u(rng, 0.85, 1.0), 48)
    cap = cap.translate([0, 0, neck_top])
    flat = _u(rng, 0.5, 1.0) if rng.random() < 0.5 else 1.0
    body = revolve(prof, 64).scale([1.0, flat, 1.0])
    mesh, parts = assemble([(body, 0, "+"), (cap.scale([1.0, max(flat, 0.8), 1.0]), 1, "+")])
    params = {
        "height": height,
        "radius": radius,
        "neck_radius": neck_r,
        "body_height": body_h,
        "cap_height": cap_h,
        "flatten_y": flat,
    }
    return _finish(
        mesh, parts, params, rng, ("label", "stripes", "plain", "noise"), 2, pattern_parts=(0,)
    )


def build_bowl(rng: np.random.Generator) -> Built:
    """Bowl: a revolved wall of thickness t over a foot, open towards +z (concave)."""
    rim = _u(rng, 0.05, 0.09)
    h = max(0.03, rim * _u(rng, 0.35, 0.7))
    foot = rim * _u(rng, 0.35, 0.6)
    t, tb, q = _u(rng, 0.003, 0.006), _u(rng, 0.004, 0.008), _u(rng, 0.45, 0.85)
    z = np.linspace(0.0, h, 24)
    r_out = foot + (rim - foot) * (z / h) ** q  # widening fast near the foot, upright at the rim
    zi = np.linspace(h, tb, 24)
    r_in = foot + (rim - foot) * (zi / h) ** q - t
    prof = np.concatenate(
        [[[0.0, 0.0]], np.stack([r_out, z], 1), np.stack([r_in, zi], 1), [[0.0, tb]]]
    )
    mesh, parts = assemble([(revolve(prof, 64), 0, "+")])
    params = {
        "rim_radius": rim,
        "height": h,
        "foot_radius": foot,
        "wall": t,
        "bottom": tb,
        "cavity_point": [0.0, 0.0, 0.5 * (tb + h)],
    }
    return _finish(mesh, parts, params, rng, ("plain", "stripes", "noise", "spots"), 1)


def build_mug(rng: np.random.Generator) -> Built:
    """Mug: tapered cup (body minus cavity) with a torus-segment handle on its side."""
    r, h = _u(rng, 0.033, 0.05), _u(rng, 0.07, 0.12)
    r_top = r * _u(rng, 1.0, 1.15)
    t, tb = _u(rng, 0.003, 0.006), _u(rng, 0.005, 0.01)
    body = revolve(np.array([(0, 0), (r, 0), (r_top, h), (0, h)]), 64)
    slope = (r_top - r) / h
    cavity = revolve(
        np.array(
            [(0, tb), (r - t + slope * tb, tb), (r_top - t + slope * 0.01, h + 0.01), (0, h + 0.01)]
        ),
        64,
    )
    tube = _u(rng, 0.004, 0.007)
    ring = min(_u(rng, 0.018, 0.032), 0.4 * h)
    stretch = _u(rng, 1.0, 1.4) if 2 * ring * 1.4 < 0.8 * h else 1.0
    torus = revolve(
        np.array(
            [
                (ring + tube * np.cos(a), tube * np.sin(a))
                for a in np.linspace(0, 2 * np.pi, 24, endpoint=False)
            ]
        ),
        32,
    )
    # Torus axis z → y (handle in the x–z plane), stretched vertically, centred just outside.
    r_mid = 0.5 * (r + r_top)
    handle = (
        torus.rotate([90.0, 0.0, 0.0])
        .scale([1.0, 1.0, stretch])
        .translate([r_mid + 0.45 * ring, 0.0, 0.5 * h])
    )
    mesh, parts = assemble([(body, 0, "+"), (handle, 1, "+"), (cavity, 0, "-")])
    body_color = random_color(rng)
    colors = np.stack([body_color, body_color if rng.random() < 0.7 else random_color(rng)])
    params = {
        "radius": r,
        "top_radius": r_top,
        "height": h,
        "wall": t,
        "bottom": tb,
        "handle_ring": ring,
        "handle_tube": tube,
        "handle_stretch": stretch,
        "cavity_point": [0.0, 0.0, 0.5 * (tb + h)],
    }
    return _finish(
        mesh,
        parts,
        params,
        rng,
        ("plain", "stripes", "label", "spots"),
        2,
        pattern_parts=(0,),
        part_colors=colors,
    )


# ----------------------------------------------------------------- boxes and blobs
def build_box(rng: np.random.Generator) -> Built:
    """Box with sides 1.5–25 cm (food boxes, wood blocks, sponges); optionally rounded edges."""
    long = _u(rng, 0.05, 0.22)
    dims = np.array([long * _u(rng, 0.3, 1.0), long * _u(rng, 0.12, 1.0), long])
    dims = np.maximum(dims, 0.015)
    rounding = 0.0
    if rng.random() < 0.35:
        rounding = _u(rng, 0.002, 0.25 * dims.min())
        corners = [
            mf.Manifold.sphere(rounding, 16).translate(
                (np.array([sx, sy, sz]) * (dims / 2 - rounding)).tolist()
            )
            for sx in (-1, 1)
            for sy in (-1, 1)
            for sz in (-1, 1)
        ]
        solid = mf.Manifold.batch_hull(corners)
    else:
        solid = mf.Manifold.cube(dims.tolist(), True)
    mesh, parts = assemble([(solid, 0, "+")])
    params = {"size": dims.tolist(), "rounding": rounding}
    return _finish(mesh, parts, params, rng, ("checker", "stripes", "label", "plain", "noise"), 1)


def _bumps(rng: np.random.Generator, dirs: np.ndarray, n: int, amp: float) -> np.ndarray:
    """Multiplicative radial bumps: n Gaussian blobs on the sphere of relative height ±amp."""
    centres = rng.normal(size=(n, 3))
    centres /= np.linalg.norm(centres, axis=1, keepdims=True) + 1e-12
    heights = rng.uniform(-amp, amp, size=n)
    widths = rng.uniform(0.25, 0.7, size=n)
    ang = np.arccos(np.clip(dirs @ centres.T, -1.0, 1.0))  # (V, n) radians
    return 1.0 + (heights * np.exp(-0.5 * (ang / widths) ** 2)).sum(axis=1)


def build_fruit(rng: np.random.Generator) -> Built:
    """Round fruit: superellipsoid + taper (pear), bumps, top dimple (apple), optional stem."""
    d = _u(rng, 0.03, 0.10)
    axes = 0.5 * d * rng.uniform(0.85, 1.15, size=3)
    axes[2] *= _u(rng, 0.8, 1.35)
    e1, e2 = _u(rng, 0.75, 1.3), _u(rng, 0.85, 1.1)
    taper, dimple = _u(rng, -0.45, 0.45), _u(rng, 0.0, 0.2) if rng.random() < 0.5 else 0.0
    n_bumps, bump_amp = int(rng.integers(0, 7)), _u(rng, 0.0, 0.08)

    def radius(dirs: np.ndarray) -> np.ndarray:
        r = superquadric_radius(dirs, np.ones(3), e1, e2) * _bumps(rng, dirs, n_bumps, bump_amp)
        return r * (1.0 - dimple * np.exp(-0.5 * ((1.0 - np.abs(dirs[:, 2])) / 0.05) ** 2))

    # Built on unit axes, then stretched: keeps vertices evenly spread on elongated shapes.
    mesh = star_mesh(radius, 4)
    v = mesh.vertices * axes
    v[:, :2] *= 1.0 + taper * v[:, 2:3] / axes[2]  # taper along z (pear, strawberry)
    mesh = trimesh.Trimesh(v, mesh.faces, process=False)
    pieces = [(to_manifold(mesh), 0, "+")]
    stem = rng.random() < 0.5
    if stem:
        # Rooted below the (possibly dimpled) top so it always merges with the body.
        sink = 0.003 + dimple * axes[2]
        sr, sl = _u(rng, 0.0015, 0.003), _u(rng, 0.006, 0.015)
        stem_solid = mf.Manifold.cylinder(sl + sink, sr, sr, 12).rotate([_u(rng, -20, 20), 0, 0])
        pieces.append((stem_solid.translate([0, 0, float(v[:, 2].max()) - sink]), 1, "+"))
    mesh, parts = assemble(pieces)
    colors = np.stack(
        [random_color(rng, value=(0.4, 1.0)), random_color(rng, hue=(0.05, 0.35), value=(0.2, 0.6))]
    )
    params = {
        "axes": axes.tolist(),
        "e1": e1,
        "e2": e2,
        "taper": taper,
        "dimple": dimple,
        "bumps": n_bumps,
        "bump_amplitude": bump_amp,
        "stem": stem,
    }
    return _finish(
        mesh,
        parts,
        params,
        rng,
        ("noise", "spots", "plain", "stripes"),
        2,
        pattern_parts=(0,),
        part_colors=colors,
    )


def build_superquadric(rng: np.random.Generator) -> Built:
    """Blocky-to-round superquadric solids (soap, sponge, padlock body, rounded blocks)."""
    axes = rng.uniform(0.012, 0.09, size=3)
    axes[2] = max(axes)  # main axis = the longest
    e1, e2 = _u(rng, 0.15, 1.0), _u(rng, 0.15, 1.0)
    unit = star_mesh(lambda dirs: superquadric_radius(dirs, np.ones(3), e1, e2), 4)
    mesh = trimesh.Trimesh(unit.vertices * axes, unit.faces, process=False)
    parts = np.zeros(len(mesh.faces), np.int32)
    params = {"axes": axes.tolist(), "e1": e1, "e2": e2}
    return _finish(mesh, parts, params, rng, ("checker", "stripes", "noise", "spots", "plain"), 1)


def build_banana(rng: np.random.Generator) -> Built:
    """Banana-like: an elongated, slightly squared superquadric bent along an arc in x–z."""
    length, r = _u(rng, 0.12, 0.22), _u(rng, 0.013, 0.022)
    axes = np.array([r, r * _u(rng, 0.85, 1.0), 0.5 * length])
    e1, e2 = _u(rng, 0.6, 1.0), _u(rng, 0.6, 1.0)
    bend = _u(rng, 0.4, 1.3)  # total arc angle [rad]
    mesh = star_mesh(lambda dirs: superquadric_radius(dirs, np.ones(3), e1, e2), 4)
    v = mesh.vertices * axes
    rho = length / bend  # bend radius: arc length along the centre line is preserved
    phi = v[:, 2] / rho
    x = rho - (rho - v[:, 0]) * np.cos(phi)
    z = (rho - v[:, 0]) * np.sin(phi)
    mesh = trimesh.Trimesh(np.stack([x, v[:, 1], z], 1), mesh.faces, process=False)
    parts = np.zeros(len(mesh.faces), np.int32)
    colors = random_color(rng, hue=(0.1, 0.3), saturation=(0.5, 1.0), value=(0.6, 1.0))[None]
    params = {"length": length, "radius": r, "e1": e1, "e2": e2, "bend": bend}
    return _finish(mesh, parts, params, rng, ("spots", "noise", "plain"), 1, part_colors=colors)
