"""Meshes prepared for the metrics, and solid occupancy of a mesh on a lattice (voxel IoU).

Occupancy at lattice centres: ray parity for closed meshes, one ray per lattice column along
+z for all its cells (exact, float64, ``O(faces + cells)``); the generalised winding number
> ½ otherwise (robust to holes). Lattice of pitch ``p`` over the normalised frame: cell ``i``
has its centre at ``(i + ½)·p − ½`` (:func:`_cell_range`).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Any

import igl
import numpy as np
import trimesh

from physgen_ros.geometry.sdf import check_mesh

_CHUNK = 1 << 20  # occupancy queries per call, bounds memory


@dataclass(frozen=True)
class _Mesh:
    vertices: np.ndarray  # (V, 3)
    faces: np.ndarray  # (F, 3), only faces with positive area
    normals: np.ndarray  # (F, 3) unit face normals
    areas: np.ndarray  # (F,)
    input_faces: np.ndarray  # (F₀, 3) the faces as given, zero-area ones included

    @functools.cached_property
    def closed(self) -> bool:
        """Every edge of the *input* faces is shared by exactly two faces (trimesh's
        ``is_watertight``). Judged before the zero-area faces go: dropping them leaves the
        surface (as a point set) unchanged but their edges unpaired. Lazy: ≈ 1.4 s at 10⁶ faces,
        and only the voxel IoU needs it."""
        return bool(trimesh.Trimesh(self.vertices, self.input_faces, process=False).is_watertight)


def _prepare(vertices: Any, faces: Any, name: str) -> _Mesh:
    """Validate a mesh and drop zero-area faces (marching cubes emits some; their normals
    are undefined and they carry no surface to sample)."""
    try:
        v, f = check_mesh(vertices, faces)
    except ValueError as err:
        raise ValueError(f"{name}: {err}") from err
    cross = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    double_area = np.linalg.norm(cross, axis=1)
    keep = double_area > 1e-12 * float(np.ptp(v, axis=0).max()) ** 2
    if not keep.any():
        raise ValueError(f"{name}: no triangle has a positive area")
    return _Mesh(v, f[keep], cross[keep] / double_area[keep, None], 0.5 * double_area[keep], f)


def _cell_range(mesh: _Mesh, pitch: float) -> tuple[np.ndarray, np.ndarray]:
    """Integer cells whose centres ``(i + ½)·pitch − ½`` lie in the mesh's box: [lo, hi)."""
    lo = np.ceil((mesh.vertices.min(axis=0) + 0.5) / pitch - 0.5).astype(np.int64)
    hi = np.floor((mesh.vertices.max(axis=0) + 0.5) / pitch - 0.5).astype(np.int64) + 1
    return lo, np.maximum(hi, lo)


def _edge_sides(
    q: np.ndarray, a: np.ndarray, b: np.ndarray, px: np.ndarray, py: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Side of the column ``(px, py)`` w.r.t. the projected edges ``a → b``: (value, sign).

    The value is the 2-D edge function ``(B − A) × (p − A)``, evaluated with the endpoints in
    index order and negated for reversed edges, so the two faces of a shared edge get exactly
    opposite values. The sign breaks ties by simulation of simplicity: the column is moved by
    an infinitesimal ``(ε, ε²)``, so a column through an edge or a vertex crosses exactly one
    of the faces there (and a face of zero projected area none).
    """
    flip = a > b
    lo_v, hi_v = np.where(flip, b, a), np.where(flip, a, b)
    ax, ay, bx, by = q[lo_v, 0], q[lo_v, 1], q[hi_v, 0], q[hi_v, 1]
    value = (bx - ax) * (py - ay) - (by - ay) * (px - ax)
    sign = np.sign(value)
    sign = np.where(sign == 0, np.sign(ay - by), sign)  # d/dε of the edge function
    sign = np.where(sign == 0, np.sign(bx - ax), sign)  # d/dε² of it
    factor = np.where(flip, -1.0, 1.0)
    return value * factor, sign * factor


def _column_parity(mesh: _Mesh, pitch: float, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Ray parity of the lattice centres with indices in [lo, hi), ``(nx, ny, nz)`` bool.

    One ray per lattice column along +z: each face is rasterised onto the column centres
    inside its x–y box (:func:`_edge_sides`), the crossing height interpolated, and a centre
    is inside when an odd number of crossings lies below it. The same definition as casting
    a ray per point (parity is direction-independent for a closed mesh), in float64 and in
    ``O(faces + cells)`` instead of one ray per cell.
    """
    n = hi - lo
    if np.any(n <= 0):
        return np.zeros(np.maximum(n, 0), bool)
    q = (mesh.vertices + 0.5) / pitch - 0.5  # lattice units: cell centres at integers
    f = mesh.faces
    tri = q[f]  # (F, 3, 3)
    x0 = np.maximum(np.ceil(tri[:, :, 0].min(axis=1)), lo[0]).astype(np.int64)
    x1 = np.minimum(np.floor(tri[:, :, 0].max(axis=1)), hi[0] - 1).astype(np.int64)
    y0 = np.maximum(np.ceil(tri[:, :, 1].min(axis=1)), lo[1]).astype(np.int64)
    y1 = np.minimum(np.floor(tri[:, :, 1].max(axis=1)), hi[1] - 1).astype(np.int64)
    wx, wy = np.maximum(x1 - x0 + 1, 0), np.maximum(y1 - y0 + 1, 0)
    count = wx * wy  # candidate columns of each face
    faces_hit = np.nonzero(count)[0]
    ends = np.cumsum(count[faces_hit])
    crossings = np.zeros((n[0] * n[1] * (n[2] + 1),), np.int64)
    # faces in blocks of about _CHUNK (face, column) pairs: bounds memory
    splits = np.searchsorted(ends, np.arange(_CHUNK, ends[-1], _CHUNK)) if len(ends) else []
    for block in np.split(faces_hit, splits):
        if len(block) == 0:
            continue
        t = np.repeat(block, count[block])
        offset = np.arange(len(t)) - np.repeat(np.cumsum(count[block]) - count[block], count[block])
        px = (x0[t] + offset // wy[t]).astype(np.float64)
        py = (y0[t] + offset % wy[t]).astype(np.float64)
        sides = [_edge_sides(q, f[t, k], f[t, (k + 1) % 3], px, py) for k in range(3)]
        hit = (sides[0][1] == sides[1][1]) & (sides[1][1] == sides[2][1]) & (sides[0][1] != 0)
        t, px, py = t[hit], px[hit], py[hit]
        e01, e12, e20 = (v[hit] for v, _ in sides)
        total = e01 + e12 + e20  # twice the signed projected area
        z = tri[t, :, 2]
        height = np.where(
            total != 0,
            (e12 * z[:, 0] + e20 * z[:, 1] + e01 * z[:, 2]) / np.where(total != 0, total, 1.0),
            z.mean(axis=1),
        )
        # a crossing at height h lies below the centres k ≥ ⌊h⌋ + 1
        k = np.clip(np.floor(height).astype(np.int64) + 1 - lo[2], 0, n[2])
        col = (px.astype(np.int64) - lo[0]) * n[1] + (py.astype(np.int64) - lo[1])
        crossings += np.bincount(col * (n[2] + 1) + k, minlength=len(crossings))
    below = np.cumsum(crossings.reshape(n[0], n[1], n[2] + 1)[:, :, : n[2]], axis=2)
    return (below & 1).astype(bool)


def _occupancy(
    mesh: _Mesh, pitch: float, lo: np.ndarray, hi: np.ndarray, where: np.ndarray | None = None
) -> np.ndarray:
    """Solid occupancy of the lattice centres with indices in [lo, hi), ``(nx, ny, nz)`` bool.

    Closed meshes: ray parity (:func:`_column_parity`). Otherwise the generalised winding
    number > ½, robust to holes, queried only at the centres in ``where`` when given (it
    costs ≈ 9 s per 10⁶ points on a 10⁵-face mesh).
    """
    if mesh.closed:
        return _column_parity(mesh, pitch, lo, hi)
    n = np.maximum(hi - lo, 0)
    out = np.zeros(n, bool)
    idx = np.argwhere(np.ones(n, bool) if where is None else where)
    for i in range(0, len(idx), _CHUNK):
        part = idx[i : i + _CHUNK]
        centres = (part + lo + 0.5) * pitch - 0.5
        inside = igl.fast_winding_number(mesh.vertices, mesh.faces, centres) > 0.5
        out[tuple(part[inside].T)] = True
    return out
