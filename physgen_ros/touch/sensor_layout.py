"""Generating a hand's sensor file: regular taxel grids projected onto the fingertip pads.

Why projection: the iCub mk3 hand has no tactile description of its own, and the XELA
fingertip patches we model are flat 4×4 grids glued onto a curved pad. We lay a regular grid in
a plane above the pad and cast one ray per taxel onto the link's visual mesh, from the palmar
side towards the finger. The first hit is the taxel position; the (vertex-interpolated) surface
normal there is the taxel normal. So taxels sit exactly on the mesh surface, which is what the
contact projection in :mod:`physgen_ros.touch.contacts` and the hand SDF assume.

Pad frame (per link, all in the link frame): ``along`` runs along the finger towards the tip,
``palmar`` points out of the pad (the side the finger flexes towards), ``across = palmar ×
along`` completes a right-handed frame. Taxels are numbered row-major: row = position along the
finger (proximal → distal), column = position across (towards +across).

Run ``python -m physgen_ros.touch.sensor_layout`` to regenerate
``urdf/icub_left_hand_mk3_sensors.yaml``.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import trimesh
import yourdfpy

from physgen_ros.geometry.urdf_mesh import load_urdf
from physgen_ros.resources import icub_model_file, resolve_package_uri, urdf_dir
from physgen_ros.touch.sensor_file import (
    DEFAULT_SENSOR_FILE,
    CanBoard,
    FingertipSensor,
    HandSensors,
    write_sensor_file,
)

XELA_BITRATE = 1_000_000
XELA_START_DATA = (7, 0)
XELA_START_BASE = 0x200
XELA_REPLY_BASE = 0x710


@dataclass(frozen=True)
class PadSpec:
    """Where and how to lay a taxel grid on one link.

    Parameters
    ----------
    link : str
        URDF link carrying the sensor.
    sensor_id : int
        Board number of the sensor.
    along, palmar : tuple of 3 floats
        Unit vectors in the link frame: finger axis towards the tip, and out of the pad.
    rows, cols : int
        Taxels along and across the finger.
    pitch_along, pitch_across : float
        Taxel spacing [m].
    center : tuple of 2 floats or None
        Grid centre as (along, across) coordinates in the link frame [m]; ``None`` centres the
        grid on the flat part of the pad (see :func:`pad_center`).
    normal_radius : float
        Radius [m] of the surface patch whose mean face normal is the taxel normal.
    max_tilt_deg : float
        Largest angle between a taxel normal and ``palmar``; a larger one means the grid runs
        off the pad, which raises ``ValueError``.
    """

    link: str
    sensor_id: int
    along: tuple[float, float, float] = (1.0, 0.0, 0.0)
    palmar: tuple[float, float, float] = (0.0, 0.0, 1.0)
    rows: int = 4
    cols: int = 4
    pitch_along: float = 0.0047
    pitch_across: float = 0.0035
    center: tuple[float, float] | None = None
    normal_radius: float = 0.001
    max_tilt_deg: float = 60.0

    def frame(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Orthonormal ``(along, across, palmar)`` in the link frame; raises on bad axes."""
        a = np.asarray(self.along, dtype=np.float64)
        p = np.asarray(self.palmar, dtype=np.float64)
        if a.shape != (3,) or p.shape != (3,) or np.linalg.norm(a) == 0 or np.linalg.norm(p) == 0:
            raise ValueError(f"{self.link}: along and palmar must be non-zero 3-vectors")
        a, p = a / np.linalg.norm(a), p / np.linalg.norm(p)
        if abs(a @ p) > 1e-6:
            raise ValueError(f"{self.link}: along and palmar must be perpendicular")
        return a, np.cross(p, a), p


def link_mesh(urdf: yourdfpy.URDF, link: str) -> trimesh.Trimesh:
    """All visual geometry of ``link`` merged into one mesh in the link frame [m]."""
    if link not in urdf.link_map:
        raise ValueError(f"link {link!r} is not in the URDF")
    parts = []
    for visual in urdf.link_map[link].visuals:
        geom = visual.geometry
        if geom.mesh is not None:
            part = trimesh.load(str(resolve_package_uri(geom.mesh.filename)), force="mesh")
            if geom.mesh.scale is not None:
                part.apply_scale(geom.mesh.scale)
        elif geom.box is not None:
            part = trimesh.creation.box(extents=geom.box.size)
        elif geom.cylinder is not None:
            part = trimesh.creation.cylinder(radius=geom.cylinder.radius,
                                             height=geom.cylinder.length)
        elif geom.sphere is not None:
            part = trimesh.creation.icosphere(radius=geom.sphere.radius)
        else:
            continue
        if visual.origin is not None:
            part.apply_transform(visual.origin)
        parts.append(part)
    if not parts:
        raise ValueError(f"link {link!r} has no visual geometry to project taxels onto")
    return trimesh.util.concatenate(parts)


def _cast(mesh: trimesh.Trimesh, points: np.ndarray, palmar: np.ndarray,
          smooth_radius: float = 0.0):
    """First hits of rays from above the pad (``+palmar``) towards ``-palmar``.

    Returns ``(hit (N,) bool, location (N, 3), normal (N, 3))``. With ``smooth_radius`` > 0 the
    normal is the mean face normal of a hexagonal bundle of 6 extra rays at that radius around
    each ray: STL meshes are faceted and their vertex normals unreliable at sharp edges, so a
    small surface average gives a steadier pad normal than one facet.
    """
    lift = 2.0 * float(np.ptp(mesh.bounds, axis=0).max()) + 0.01
    offsets = np.zeros((1, 3))
    if smooth_radius > 0:
        helper = np.eye(3)[np.argmin(np.abs(palmar))]
        e1 = np.cross(palmar, helper)
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(palmar, e1)
        ang = np.arange(6) * np.pi / 3
        ring = smooth_radius * (np.cos(ang)[:, None] * e1 + np.sin(ang)[:, None] * e2)
        offsets = np.vstack([offsets, ring])
    n_pts, n_off = len(points), len(offsets)
    origins = (points[:, None, :] + offsets[None, :, :]).reshape(-1, 3) + lift * palmar
    dirs = np.tile(-palmar, (len(origins), 1))
    loc, ray_idx, tri_idx = mesh.ray.intersects_location(origins, dirs, multiple_hits=False)
    centre_ray = ray_idx % n_off == 0
    hit = np.zeros(n_pts, dtype=bool)
    hit[ray_idx[centre_ray] // n_off] = True
    location = np.full((n_pts, 3), np.nan)
    location[ray_idx[centre_ray] // n_off] = loc[centre_ray]
    summed = np.zeros((n_pts, 3))
    np.add.at(summed, ray_idx // n_off, mesh.face_normals[tri_idx])
    norm = np.linalg.norm(summed, axis=1, keepdims=True)
    normal = np.where(hit[:, None] & (norm > 0), summed / np.maximum(norm, 1e-12), np.nan)
    return hit, location, normal


def pad_center(mesh: trimesh.Trimesh, spec: PadSpec, step: float = 0.0005,
               flat_deg: float = 30.0, depth: float = 0.002) -> np.ndarray:
    """Centre (along, across) [m] of the flat, outermost part of the pad.

    Rays on a ``step`` lattice over the mesh's footprint; the pad is the hits whose normal is
    within ``flat_deg`` of ``palmar`` and whose height along ``palmar`` is within ``depth`` of
    the 90th-percentile height (this drops the joint gap and the finger sides). The centre is
    the middle of the pad's extent along and across.
    """
    a, c, p = spec.frame()
    corners = mesh.bounds[np.array(np.meshgrid([0, 1], [0, 1], [0, 1])).reshape(3, -1).T,
                          [0, 1, 2]]
    ua, uc = corners @ a, corners @ c
    ga = np.arange(ua.min(), ua.max() + step, step)
    gc = np.arange(uc.min(), uc.max() + step, step)
    aa, cc = np.meshgrid(ga, gc, indexing="ij")
    pts = aa.reshape(-1, 1) * a + cc.reshape(-1, 1) * c
    hit, loc, nrm = _cast(mesh, pts, p)
    flat = hit.copy()
    flat[hit] = nrm[hit] @ p >= np.cos(np.radians(flat_deg))
    if not flat.any():
        raise ValueError(f"{spec.link}: no surface faces the palmar direction {spec.palmar}")
    height = loc[flat] @ p
    pad = np.flatnonzero(flat)[height >= np.percentile(height, 90) - depth]
    pa, pc = loc[pad] @ a, loc[pad] @ c
    return np.array([(pa.min() + pa.max()) / 2, (pc.min() + pc.max()) / 2])


def project_taxel_grid(mesh: trimesh.Trimesh, spec: PadSpec) -> tuple[np.ndarray, np.ndarray]:
    """Taxel positions and outward normals ``(rows·cols, 3)`` in the link frame [m], row-major.

    Raises ``ValueError`` if a ray misses the mesh or lands on a surface tilted more than
    ``spec.max_tilt_deg`` from the palmar direction (the grid does not fit the pad).
    """
    if spec.rows < 1 or spec.cols < 1 or spec.pitch_along <= 0 or spec.pitch_across <= 0:
        raise ValueError(f"{spec.link}: rows/cols must be ≥ 1 and pitches > 0")
    a, c, p = spec.frame()
    center = pad_center(mesh, spec) if spec.center is None else np.asarray(spec.center, float)
    r = (np.arange(spec.rows) - (spec.rows - 1) / 2) * spec.pitch_along + center[0]
    k = (np.arange(spec.cols) - (spec.cols - 1) / 2) * spec.pitch_across + center[1]
    rr, kk = np.meshgrid(r, k, indexing="ij")  # row-major: rows along, columns across
    pts = rr.reshape(-1, 1) * a + kk.reshape(-1, 1) * c
    hit, loc, nrm = _cast(mesh, pts, p, smooth_radius=spec.normal_radius)
    if not hit.all():
        raise ValueError(f"{spec.link}: taxels {np.flatnonzero(~hit).tolist()} miss the mesh")
    tilt = np.degrees(np.arccos(np.clip(nrm @ p, -1.0, 1.0)))
    if tilt.max() > spec.max_tilt_deg:
        raise ValueError(
            f"{spec.link}: taxel normals tilt up to {tilt.max():.0f}° from palmar "
            f"(limit {spec.max_tilt_deg}°): the grid runs off the pad"
        )
    return loc, nrm


def xela_board(sensor: FingertipSensor) -> CanBoard:
    """Our default multi-board ID scheme: board b starts on ``0x200|b`` with ``[7, 0]``; its
    taxel t answers on ``0x710 + 16·(b − 1) + t``.

    Board 1 matches the single-board public drivers (``0x710 + taxel``); the 16-id blocks for
    further boards are an assumption (schemes differ by model), hence kept in the sensor file.
    """
    base = XELA_REPLY_BASE + 16 * (sensor.sensor_id - 1)
    return CanBoard(
        sensor_id=sensor.sensor_id,
        start_id=XELA_START_BASE | sensor.sensor_id,
        start_data=XELA_START_DATA,
        reply_ids=tuple(base + int(t) for t in sensor.taxel_ids),
    )


def generate_hand_sensors(urdf: yourdfpy.URDF, pads: Sequence[PadSpec], hand: str,
                          root_link: str | None = None) -> HandSensors:
    """Project each pad's grid onto its link and assemble a validated :class:`HandSensors`."""
    sensors = []
    for spec in pads:
        pos, nrm = project_taxel_grid(link_mesh(urdf, spec.link), spec)
        sensors.append(FingertipSensor(spec.sensor_id, spec.link,
                                       np.arange(len(pos)), pos, nrm))
    layout = {
        "method": "regular grid in the pad plane, ray-cast along -palmar onto the visual mesh",
        "pads": [{k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(s).items()}
                 for s in pads],
    }
    return HandSensors(
        hand=hand,
        root_link=root_link or urdf.base_link,
        sensors=tuple(sensors),
        bitrate=XELA_BITRATE,
        boards=tuple(xela_board(s) for s in sensors),
        layout=layout,
    )


def icub_mk3_left_pads() -> tuple[PadSpec, ...]:
    """Pads for the iCub mk3 left hand: one 4×4 grid on each of its four fingertip links.

    The mk3 URDF has four fingers and so four fingertip links (thumb, index, medium, pinky):
    there is no ring finger link, so the 'five fingertips' of the issue are four here. In every
    fingertip frame the finger runs along +x and flexes towards +z (checked by FK: flexing the
    distal joint moves the tip towards +z), so +z is the palmar side. 4×4 follows the XELA
    uSkin patches; 4.7 mm pitch along the finger is the uSkin pitch, across the finger it is
    3.5 mm because the flat pad is only ~12 mm wide.
    """
    names = ("thumb", "index", "medium", "pinky")
    return tuple(PadSpec(link=f"l_hand_{n}_fingertip_link", sensor_id=i + 1)
                 for i, n in enumerate(names))


def main(argv: Sequence[str] | None = None) -> None:
    """Regenerate the iCub mk3 left-hand sensor file (or write it to ``--out``)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=urdf_dir() / DEFAULT_SENSOR_FILE)
    args = parser.parse_args(argv)
    hand = generate_hand_sensors(load_urdf(icub_model_file("left_hand_mk3")),
                                 icub_mk3_left_pads(), hand="icub_left_hand_mk3")
    header = (
        "Tactile sensors of the iCub mk3 left hand (icub-models robots/left_hand_mk3).\n"
        "GENERATED by `python -m physgen_ros.touch.sensor_layout`: edit the PadSpecs, not this "
        "file.\n"
        "Positions [m] and outward unit normals are in each sensor's fingertip link frame;\n"
        "taxels row-major (rows along the finger, proximal to distal). CAN ids are decimal:\n"
        "board b starts on 0x200|b with [7, 0]; taxel t answers on 0x710 + 16(b-1) + t."
    )
    print(write_sensor_file(hand, args.out, header=header))


if __name__ == "__main__":
    main()
