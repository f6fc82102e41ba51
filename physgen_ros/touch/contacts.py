"""Touch: taxel contacts → contact points in the camera frame → the touch tensor T = [C, D].

The paper (Method, "Finetuning with Occlusion, Proprioception, and Touch"; supp. "Real-world
Dataset") thresholds taxel activations, projects the contact locations onto the fingertip
surface and maps them into the grid with the same hand pose used to voxelise the hand. Here:

1. :func:`contact_points_link` — which taxels are in contact (from
   :class:`physgen_ros.touch.xela.TactileReadings`), as link-frame points on the fingertip surface.
   Per-taxel contacts are taxel centres, which the sensor file already puts on the surface; a
   per-sensor load-weighted centroid lies under a curved pad and is projected back onto the
   surface along its normal (:func:`project_onto_surface`).
2. :func:`link_points_to_camera` — through the link transforms of the hand's FK
   (``HandModel.link_transforms(...)``: ``{link: (4, 4)}``, link → camera frame), so the
   contacts and the hand SDF share one pose.
3. :func:`touch_tensor` — on a :class:`physgen_ros.geometry.grid.GridPlacement`:

   - ``C`` (channel 0): 1 at every voxel whose cell holds a contact point, else 0.
   - ``D`` (channel 1): for every voxel, the Euclidean distance in normalised grid units from
     its centre to the nearest **contact voxel centre** (not to the sub-voxel contact point), so
     D = 0 exactly where C = 1 and D is the lattice distance transform of C — the paper's
     "distance to the nearest contact voxel".
   - No contact (none given, or none inside Ω): C ≡ 0 and D ≡ :data:`NO_CONTACT_DISTANCE` =
     2√3, the grid diagonal. Every in-grid distance is smaller, so "no touch" is the far end of
     D's range — the limit of a contact receding out of the grid — rather than D ≡ 0, which
     would read as "contact everywhere" to a CNN. The constant field carries no spatial
     signal, so the touch encoder's output is the same for every no-touch sample.
   - Contact points outside Ω are dropped (they cannot be placed in the grid).

Arrays are ``(2, R, R, R)`` float32 laid out ``[z, y, x]`` like every grid tensor.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
from scipy import ndimage

from physgen_ros.geometry.grid import GridPlacement
from physgen_ros.geometry.transforms import check_transform
from physgen_ros.touch.sensor_file import FingertipSensor, HandSensors
from physgen_ros.touch.xela import TactileReadings

NO_CONTACT_DISTANCE = 2.0 * np.sqrt(3.0)
# Up to this many distinct contact voxels, a separable brute-force minimum over contacts beats
# scipy's distance transform (measured at 64³ on 2 cores: 14 ms for 40 contacts, 21 ms for 64,
# vs 20–30 ms for the EDT at any count); both are exact.
_BRUTE_FORCE_MAX = 64


def project_onto_surface(
    points: Any, normals: Any, sensor: FingertipSensor, mesh: Any = None
) -> np.ndarray:
    """Move link-frame points along their normals onto the fingertip surface.

    Parameters
    ----------
    points : (K, 3) array_like
        Points in the sensor's link frame [m] (e.g. a contact centroid under a curved pad).
    normals : (K, 3) array_like
        Directions to move along (outward), link frame; need not be unit length.
    sensor : FingertipSensor
        Supplies the surface when no mesh is given: the tangent plane of the nearest taxel.
    mesh : trimesh.Trimesh, optional
        The link's mesh in the link frame; if given, the point goes to the first surface hit
        coming from outside along ``-normal`` (falls back to the tangent plane on a miss).

    Returns
    -------
    (K, 3) ndarray
        Projected points, link frame [m]. A taxel centre maps to itself.
    """
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    n = np.asarray(normals, dtype=np.float64).reshape(-1, 3)
    if p.shape != n.shape or not (np.isfinite(p).all() and np.isfinite(n).all()):
        raise ValueError("points and normals must be finite arrays of the same shape (K, 3)")
    length = np.linalg.norm(n, axis=1, keepdims=True)
    if (length == 0).any():
        raise ValueError("normals must be non-zero")
    n = n / length
    nearest = np.argmin(np.linalg.norm(p[:, None] - sensor.positions[None], axis=2), axis=1)
    t, nt = sensor.positions[nearest], sensor.normals[nearest]
    cos = np.einsum("kj,kj->k", n, nt)
    gap = np.einsum("kj,kj->k", t - p, nt)  # signed distance to the tangent plane along nt
    # Along n until the nearest taxel's tangent plane; straight onto the plane if n ∥ plane.
    out = p + gap[:, None] * nt
    ok = np.abs(cos) > 1e-3
    out[ok] = p[ok] + (gap[ok] / cos[ok])[:, None] * n[ok]
    if mesh is not None and len(p):
        lift = 0.05  # metres: far outside any fingertip, so the first hit is the outer surface
        loc, ray, _ = mesh.ray.intersects_location(p + lift * n, -n, multiple_hits=False)
        out[ray] = loc
    return out


def contact_points_link(
    hand: HandSensors, readings: TactileReadings, mode: str = "taxels"
) -> dict[str, np.ndarray]:
    """Contact points per link, in each link's frame [m], on the fingertip surface.

    Parameters
    ----------
    hand : HandSensors
    readings : TactileReadings
        Taxels with ``contact`` set are used.
    mode : {"taxels", "centroid"}
        ``"taxels"``: one point per contacted taxel (its centre). ``"centroid"``: one point per
        sensor in contact, the Z-load-weighted mean of its contacted taxels, projected onto the
        surface along the weighted mean normal.

    Returns
    -------
    dict
        ``{link: (K, 3) ndarray}`` for links with at least one contact.
    """
    if mode not in ("taxels", "centroid"):
        raise ValueError(f"mode must be 'taxels' or 'centroid', got {mode!r}")
    on = np.flatnonzero(readings.contact)
    out: dict[str, np.ndarray] = {}
    if len(on) == 0:
        return out
    pos, nrm = hand.geometry(readings.sensor_ids[on], readings.taxel_ids[on])
    for sid in np.unique(readings.sensor_ids[on]):
        sel = readings.sensor_ids[on] == sid
        sensor = hand.sensor(int(sid))
        if mode == "taxels":
            out[sensor.link] = pos[sel]
            continue
        w = np.maximum(readings.delta[on][sel, 2].astype(np.float64), 1e-9)
        centre = (w[:, None] * pos[sel]).sum(0) / w.sum()
        normal = (w[:, None] * nrm[sel]).sum(0)
        if np.linalg.norm(normal) < 1e-9:  # opposite normals cancel: fall back to the mean
            normal = nrm[sel].mean(0) + 1e-9
        out[sensor.link] = project_onto_surface(centre[None], normal[None], sensor)
    return out


def link_points_to_camera(
    points_by_link: Mapping[str, Any], link_transforms: Mapping[str, Any]
) -> np.ndarray:
    """Stack link-frame points into one camera-frame array.

    Parameters
    ----------
    points_by_link : mapping
        ``{link: (K, 3)}`` link-frame points [m].
    link_transforms : mapping
        ``{link: (4, 4)}`` homogeneous transforms link → camera frame (the hand model's FK,
        ``HandModel.link_transforms``), numpy arrays or torch tensors; unbatched.

    Returns
    -------
    (ΣK, 3) ndarray
        Camera-frame points [m], in ``points_by_link`` order.
    """
    chunks = [np.zeros((0, 3))]
    for link, pts in points_by_link.items():
        if link not in link_transforms:
            raise ValueError(f"no transform for link {link!r} (have {sorted(link_transforms)})")
        # torch tensors from HandModel.link_transforms are detached: contacts are
        # observations, no gradient flows through them
        t = check_transform(link_transforms[link], f"transform of {link!r}")
        p = np.asarray(pts, dtype=np.float64).reshape(-1, 3)
        if not np.isfinite(p).all():
            raise ValueError(f"points of {link!r} contain NaN or infinite values")
        chunks.append(p @ t[:3, :3].T + t[:3, 3])
    return np.concatenate(chunks)


def contacts_in_camera(
    hand: HandSensors,
    readings: TactileReadings,
    link_transforms: Mapping[str, Any],
    mode: str = "taxels",
) -> np.ndarray:
    """Contact points ``(K, 3)`` in the camera frame [m]: :func:`contact_points_link` + FK."""
    return link_points_to_camera(contact_points_link(hand, readings, mode), link_transforms)


def contact_voxels(points: Any, placement: GridPlacement) -> np.ndarray:
    """Distinct voxel indices ``(M, 3)`` int64, (x, y, z) order, of camera-frame points in Ω."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if len(p) == 0:
        return np.zeros((0, 3), dtype=np.int64)
    idx = np.floor(np.asarray(placement.metric_to_index(p)) + 0.5).astype(np.int64)
    inside = np.all((idx >= 0) & (idx < placement.resolution), axis=1)
    return np.unique(idx[inside], axis=0)


def touch_tensor(points: Any, placement: GridPlacement) -> np.ndarray:
    """The touch tensor T = [C, D] of camera-frame contact points on a grid.

    Parameters
    ----------
    points : (K, 3) array_like
        Contact points in the camera frame [m]; K may be 0. Points outside Ω are dropped.
    placement : GridPlacement
        The grid (R voxels per axis).

    Returns
    -------
    (2, R, R, R) float32 ndarray, [z, y, x]
        Channel 0: C, binary contact occupancy. Channel 1: D, distance [normalised units] from
        each voxel centre to the nearest contact voxel centre; ≡ :data:`NO_CONTACT_DISTANCE`
        when there is no contact in Ω (see the module docstring).
    """
    res = placement.resolution
    vox = contact_voxels(points, placement)
    out = np.zeros((2, res, res, res), dtype=np.float32)
    if len(vox) == 0:
        out[1] = NO_CONTACT_DISTANCE
        return out
    out[0, vox[:, 2], vox[:, 1], vox[:, 0]] = 1.0
    h = placement.voxel_size_normalized
    if len(vox) <= _BRUTE_FORCE_MAX:
        # min over contacts of dz² + dy² + dx², each term a (R,) vector per contact: separable,
        # so one broadcasted add per contact instead of R³·K distance evaluations in Python.
        cells = np.arange(res, dtype=np.float32)
        d2 = [((cells[None, :] - vox[:, a, None]) * h) ** 2 for a in range(3)]  # (M, R) each
        best = np.full((res, res, res), np.inf, dtype=np.float32)
        tmp = np.empty_like(best)
        for k in range(len(vox)):
            zy = d2[2][k][:, None] + d2[1][k][None, :]  # (R, R)
            np.add(zy[:, :, None], d2[0][k][None, None, :], out=tmp)
            np.minimum(best, tmp, out=best)
        out[1] = np.sqrt(best)
    else:
        out[1] = ndimage.distance_transform_edt(out[0] == 0, sampling=h)
    return out
