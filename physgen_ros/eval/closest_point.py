"""Exact closest points on a triangle mesh, fast for a point set that moves a little per call.

ICP (``pose_metrics.icp_to_mesh``) asks 100 times for the closest surface point of the same
5000 points, each time moved by a small rigid update. libigl's AABB query (point-cloud-utils'
is no faster) costs 3–15 µs a point here: the ICP of one record took 0.4–7.6 s (bananas:
a baseline's points lie far off the thin shape), most of an evaluation. Same answers, faster:

- :class:`MeshClosestPoints`: a bounding-volume hierarchy over the faces (median splits,
  leaves of ≤ 4 faces), compiled with numba, traversed nearer child first and pruned by the
  best squared distance so far, points answered in parallel; optionally started from a
  *hint* face per point, whose distance bounds the search (the answer does not depend on it).
- :class:`MovingClosestPoints`: each point also keeps the faces within ``D + 2μ`` of where it
  was last searched (``D`` its distance there). While it stays within μ of that anchor its
  closest face is among them: ``D(p) ≤ D + μ``, and every other face is ≥ ``D + 2μ − μ``
  away. So a call tests a few kept faces per point and searches the tree only for the points
  that moved farther (from their previous closest face).

Closest points on a triangle: Ericson, *Real-Time Collision Detection*, §5.1.5. They agree
with libigl's to rounding (tests); at a tie (a point closest to a shared edge or vertex) the
face named may differ, the point does not. ICP through this module gives libigl's result to
~1e-13° (test), 2–4× faster (measured on the grasp_test objects).
"""

from __future__ import annotations

from typing import Any

import numba
import numpy as np

from physgen_ros.geometry.sdf import check_mesh, check_points

LEAF_SIZE = 4
# MovingClosestPoints: μ as a fraction of the mesh's longest box side, and the most faces a
# point keeps (more: it is searched in the tree every call). Speed only; measured on ICP of
# baseline predictions onto the grasp_test objects (measured when it was written).
MOVING_MARGIN = 0.002
MOVING_KEEP = 128


@numba.njit(cache=True, inline="always")
def _on_segment(px, py, pz, ax, ay, az, bx, by, bz):  # pragma: no cover - compiled
    ex, ey, ez = bx - ax, by - ay, bz - az
    length_sq = ex * ex + ey * ey + ez * ez
    t = 0.0
    if length_sq > 0.0:
        t = min(max(((px - ax) * ex + (py - ay) * ey + (pz - az) * ez) / length_sq, 0.0), 1.0)
    return ax + t * ex, ay + t * ey, az + t * ez


@numba.njit(cache=True)
def _closest_on_triangle(px, py, pz, tri, f):  # pragma: no cover - compiled
    """Ericson, Real-Time Collision Detection §5.1.5: the closest point ``(x, y, z)`` of
    triangle ``f`` of ``tri`` ``(F, 9)`` (a, b, c) to p, in scalars (small arrays would be
    heap allocations in the hot loop).

    A triangle without area (collinear or coincident vertices) is its three edges."""
    ax, ay, az = tri[f, 0], tri[f, 1], tri[f, 2]
    bx, by, bz = tri[f, 3], tri[f, 4], tri[f, 5]
    cx, cy, cz = tri[f, 6], tri[f, 7], tri[f, 8]
    abx, aby, abz = bx - ax, by - ay, bz - az
    acx, acy, acz = cx - ax, cy - ay, cz - az
    nx = aby * acz - abz * acy
    ny = abz * acx - abx * acz
    nz = abx * acy - aby * acx
    ab2 = abx * abx + aby * aby + abz * abz
    ac2 = acx * acx + acy * acy + acz * acz
    if nx * nx + ny * ny + nz * nz <= 1e-24 * ab2 * ac2:
        qx, qy, qz = _on_segment(px, py, pz, ax, ay, az, bx, by, bz)
        best = (qx - px) ** 2 + (qy - py) ** 2 + (qz - pz) ** 2
        rx, ry, rz = _on_segment(px, py, pz, bx, by, bz, cx, cy, cz)
        d = (rx - px) ** 2 + (ry - py) ** 2 + (rz - pz) ** 2
        if d < best:
            qx, qy, qz, best = rx, ry, rz, d
        rx, ry, rz = _on_segment(px, py, pz, ax, ay, az, cx, cy, cz)
        d = (rx - px) ** 2 + (ry - py) ** 2 + (rz - pz) ** 2
        if d < best:
            qx, qy, qz = rx, ry, rz
        return qx, qy, qz
    apx, apy, apz = px - ax, py - ay, pz - az
    d1 = abx * apx + aby * apy + abz * apz
    d2 = acx * apx + acy * apy + acz * apz
    if d1 <= 0.0 and d2 <= 0.0:
        return ax, ay, az
    bpx, bpy, bpz = px - bx, py - by, pz - bz
    d3 = abx * bpx + aby * bpy + abz * bpz
    d4 = acx * bpx + acy * bpy + acz * bpz
    if d3 >= 0.0 and d4 <= d3:
        return bx, by, bz
    vc = d1 * d4 - d3 * d2
    if vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0:
        v = d1 / (d1 - d3)
        return ax + v * abx, ay + v * aby, az + v * abz
    cpx, cpy, cpz = px - cx, py - cy, pz - cz
    d5 = abx * cpx + aby * cpy + abz * cpz
    d6 = acx * cpx + acy * cpy + acz * cpz
    if d6 >= 0.0 and d5 <= d6:
        return cx, cy, cz
    vb = d5 * d2 - d1 * d6
    if vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0:
        w = d2 / (d2 - d6)
        return ax + w * acx, ay + w * acy, az + w * acz
    va = d3 * d6 - d5 * d4
    if va <= 0.0 and (d4 - d3) >= 0.0 and (d5 - d6) >= 0.0:
        w = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        return bx + w * (cx - bx), by + w * (cy - by), bz + w * (cz - bz)
    denom = 1.0 / (va + vb + vc)
    v, w = vb * denom, vc * denom
    return ax + abx * v + acx * w, ay + aby * v + acy * w, az + abz * v + acz * w


@numba.njit(cache=True)
def _build(centroid, tri_lo, tri_hi, leaf_size):  # pragma: no cover - compiled
    n = centroid.shape[0]
    order = np.arange(n)
    cap = 2 * n + 1
    lo = np.empty((cap, 3))
    hi = np.empty((cap, 3))
    child = np.full(cap, -1, dtype=np.int64)  # left child; the right one is child + 1
    start = np.zeros(cap, dtype=np.int64)
    count = np.zeros(cap, dtype=np.int64)
    stack = np.empty((cap, 3), dtype=np.int64)
    stack[0] = (0, 0, n)
    top, nodes = 1, 1
    while top > 0:
        top -= 1
        node, s, e = stack[top]
        idx = order[s:e]
        for k in range(3):
            lo[node, k] = tri_lo[idx, k].min()
            hi[node, k] = tri_hi[idx, k].max()
        if e - s <= leaf_size:
            start[node], count[node] = s, e - s
            continue
        ext = np.empty(3)
        for k in range(3):
            ext[k] = centroid[idx, k].max() - centroid[idx, k].min()
        axis = np.argmax(ext)
        order[s:e] = idx[np.argsort(centroid[idx, axis], kind="mergesort")]
        mid = (s + e) // 2
        child[node] = nodes
        stack[top] = (nodes, s, mid)
        stack[top + 1] = (nodes + 1, mid, e)
        top += 2
        nodes += 2
    box = np.concatenate((lo[:nodes], hi[:nodes]), axis=1)
    return box, child[:nodes], start[:nodes], count[:nodes], order


@numba.njit(cache=True)
def _box_sq(px, py, pz, box, node):  # pragma: no cover - compiled
    """Squared distance of p to the box ``box[node]`` = (lo xyz, hi xyz)."""
    dx = max(box[node, 0] - px, 0.0, px - box[node, 3])
    dy = max(box[node, 1] - py, 0.0, py - box[node, 4])
    dz = max(box[node, 2] - pz, 0.0, pz - box[node, 5])
    return dx * dx + dy * dy + dz * dz


@numba.njit(cache=True, parallel=True)
def _query(points, hint, tri, box, child, start, count, margin, anchor, cand, ncand, chunks):
    """All points, ``chunks`` blocks in parallel (the same result for any count).

    ``tri`` ``(F, 9)`` in leaf order: a leaf holds rows ``start … start + count``. With
    ``margin`` μ > 0 each point also keeps the faces within ``D + 2μ`` of where it was
    searched (``anchor``; ``cand``/``ncand``, −1: too many to keep) and answers from them
    alone while it stays within μ of that anchor (module docstring)."""  # pragma: no cover
    n = points.shape[0]
    sq_out = np.empty(n)
    face_out = np.empty(n, dtype=np.int64)
    closest_out = np.empty((n, 3))
    searched = np.zeros(n, dtype=np.int64)
    for chunk in numba.prange(chunks):
        _query_block(points, hint, tri, box, child, start, count, margin, anchor, cand, ncand,
                     sq_out, face_out, closest_out, searched,
                     chunk * n // chunks, (chunk + 1) * n // chunks)
    return sq_out, face_out, closest_out, searched.sum()


@numba.njit(cache=True)
def _query_block(points, hint, tri, box, child, start, count, margin, anchor, cand, ncand,
                 sq_out, face_out, closest_out, searched, first, last):  # pragma: no cover
    stack = np.empty(128, dtype=np.int64)
    cap = cand.shape[1]
    kept_face = np.empty(4 * cap, dtype=np.int64)  # faces met within the margin, this point
    kept_sq = np.empty(4 * cap)
    for i in range(first, last):
        px, py, pz = points[i, 0], points[i, 1], points[i, 2]
        best, best_face = np.inf, -1
        bx = by = bz = 0.0
        moved = (px - anchor[i, 0]) ** 2 + (py - anchor[i, 1]) ** 2 + (pz - anchor[i, 2]) ** 2
        if margin > 0.0 and ncand[i] >= 0 and moved <= margin * margin:
            # Every face not kept was ≥ D_a + 2μ from the anchor, so ≥ D_a + μ ≥ D(p) here.
            for k in range(ncand[i]):
                f = cand[i, k]
                qx, qy, qz = _closest_on_triangle(px, py, pz, tri, f)
                d = (qx - px) ** 2 + (qy - py) ** 2 + (qz - pz) ** 2
                if d < best:
                    best, best_face, bx, by, bz = d, f, qx, qy, qz
            sq_out[i], face_out[i] = best, best_face
            closest_out[i, 0], closest_out[i, 1], closest_out[i, 2] = bx, by, bz
            continue
        searched[i] = 1
        kept = 0
        if hint[i] >= 0:
            best_face = hint[i]
            bx, by, bz = _closest_on_triangle(px, py, pz, tri, best_face)
            best = (bx - px) ** 2 + (by - py) ** 2 + (bz - pz) ** 2
            kept_face[0], kept_sq[0], kept = best_face, best, 1
        reach = (np.sqrt(best) + 2.0 * margin) ** 2  # = best when margin = 0
        stack[0] = 0
        top = 1
        while top > 0:
            top -= 1
            node = stack[top]
            if _box_sq(px, py, pz, box, node) >= reach:
                continue
            if child[node] < 0:
                for f in range(start[node], start[node] + count[node]):
                    if f == hint[i]:
                        continue
                    qx, qy, qz = _closest_on_triangle(px, py, pz, tri, f)
                    d = (qx - px) ** 2 + (qy - py) ** 2 + (qz - pz) ** 2
                    if d < reach and kept < kept_face.shape[0]:
                        kept_face[kept], kept_sq[kept] = f, d
                        kept += 1
                    elif d < reach:
                        kept = kept_face.shape[0] + 1  # overflow: keep nothing
                    if d < best:
                        best, best_face, bx, by, bz = d, f, qx, qy, qz
                        reach = (np.sqrt(best) + 2.0 * margin) ** 2
                continue
            left, right = child[node], child[node] + 1
            if _box_sq(px, py, pz, box, left) <= _box_sq(px, py, pz, box, right):
                stack[top], stack[top + 1] = right, left  # the nearer child is searched first
            else:
                stack[top], stack[top + 1] = left, right
            top += 2
        sq_out[i], face_out[i] = best, best_face
        closest_out[i, 0], closest_out[i, 1], closest_out[i, 2] = bx, by, bz
        if margin > 0.0:
            anchor[i, 0], anchor[i, 1], anchor[i, 2] = px, py, pz
            ncand[i] = -1
            if kept <= kept_face.shape[0]:
                m = 0
                for k in range(kept):  # the final reach: faces within D + 2μ
                    if kept_sq[k] < reach:
                        if m == cap:
                            m = -1
                            break
                        cand[i, m] = kept_face[k]
                        m += 1
                ncand[i] = m


class MeshClosestPoints:
    """Exact closest points on one triangle mesh, for many queries (module docstring).

    Parameters
    ----------
    vertices, faces
        The mesh (any unit and frame). Zero-area faces are allowed (they count as their
        edges).
    """

    def __init__(self, vertices: Any, faces: Any) -> None:
        v, f = check_mesh(vertices, faces)
        tri = v[f]  # (F, 3, 3)
        box, child, start, count, order = _build(
            tri.mean(axis=1), tri.min(axis=1), tri.max(axis=1), LEAF_SIZE
        )
        self.order = order  # leaf-order row → face index of the input
        self.rank = np.argsort(order)  # face index → leaf-order row (for hints)
        self.tree = (np.ascontiguousarray(tri[order].reshape(-1, 9)), box, child, start, count)
        self.extent = float(np.ptp(v, axis=0).max()) or 1.0
        # The traversal stack holds ≤ 1 + depth entries per level; median splits keep the
        # depth at ⌈log2(F / LEAF_SIZE)⌉ + 1, far under the compiled stack of 128.
        self.n_faces = len(f)

    def query(
        self, points: Any, hint: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Squared distances ``(N,)``, closest faces ``(N,)`` and closest points ``(N, 3)``.

        ``hint`` ``(N,)``: a face index per point to start from (``-1``: none), e.g. the
        faces this returned for the points' previous positions. It changes the time only.
        """
        p = np.ascontiguousarray(check_points(points, "points"))
        if hint is None:
            hint = np.full(len(p), -1, dtype=np.int64)
        hint = np.asarray(hint, dtype=np.int64)
        if hint.shape != (len(p),) or hint.max(initial=-1) >= self.n_faces:
            raise ValueError(f"hint must be ({len(p)},) face indices < {self.n_faces} or -1")
        hint = np.where(hint >= 0, self.rank[np.maximum(hint, 0)], -1)
        sq, row, closest, _ = _query(p, hint, *self.tree, 0.0, *_no_cache(len(p)), _chunks(p))
        return sq, self.order[row], closest


def _chunks(points: np.ndarray) -> int:
    return max(1, min(len(points) // 256, 4 * numba.get_num_threads()))


def _no_cache(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    return np.zeros((n, 3)), np.zeros((n, 1), dtype=np.int64), np.full(n, -1, dtype=np.int64)


class MovingClosestPoints:
    """Exact closest points of one point set that moves a little between calls (ICP).

    Each point keeps the faces within ``D + 2μ`` of where it was last searched and answers
    from them while it stays within μ of there; a point that moved farther is searched
    again, from its previous closest face. μ (``margin``, a fraction of the mesh's longest
    box side) changes the time only: larger keeps more faces, searches less often.
    """

    def __init__(self, mesh: MeshClosestPoints, margin: float = MOVING_MARGIN,
                 keep: int = MOVING_KEEP) -> None:
        if not margin > 0.0 or keep < 1:
            raise ValueError(f"margin must be > 0 and keep ≥ 1, got {margin}, {keep}")
        self.mesh = mesh
        self.margin = float(margin) * mesh.extent
        self.keep = int(keep)
        self.state: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self.faces: np.ndarray | None = None  # leaf-order rows of the last answer
        self.searched = 0  # points searched in the tree (the others answered from their faces)

    def __call__(self, points: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Squared distances ``(N,)``, closest faces ``(N,)``, closest points ``(N, 3)``."""
        p = np.ascontiguousarray(check_points(points, "points"))
        if self.state is None or len(self.state[0]) != len(p):
            n = len(p)
            self.state = (np.zeros((n, 3)), np.zeros((n, self.keep), dtype=np.int64),
                          np.full(n, -1, dtype=np.int64))
            self.faces = np.full(n, -1, dtype=np.int64)
        sq, self.faces, closest, searched = _query(
            p, self.faces, *self.mesh.tree, self.margin, *self.state, _chunks(p)
        )
        self.searched += int(searched)
        return sq, self.mesh.order[self.faces], closest
