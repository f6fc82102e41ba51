"""Procedural object families at YCB-like metric sizes, each with a procedural appearance.

Every object is built from an explicit integer seed (``make_object(family, seed)``): the same
family and seed give the same mesh bytes and the same appearance, in any process.

Canonical object frame (every family):

- metres; the origin is the centre of the mesh's axis-aligned bounding box;
- +z is the object's main axis: the axis of revolution of cans, bottles, bowls and mugs (the
  opening of bowls and mugs towards +z), the long axis of boxes, fruit, bananas and tools.

Meshes are watertight: parts are combined with exact mesh booleans (manifold3d), so the
union of a mug's body and handle or a hammer's handle and head is one closed surface, and
cavities (bowls, mugs, spoon bowls) are real concavities — points inside them are outside
the mesh. Fruit and superquadrics are star-shaped deformations of an icosphere (closed by
construction). Each face carries a part index (body, cap, handle, head, ...) so parts get
their own colours.
"""

from __future__ import annotations

import zlib
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import trimesh

from physgen_ros.data import families as fam
from physgen_ros.data import tool_families as tools
from physgen_ros.data.appearance import Appearance

# Every procedural object's largest extent is kept in this range [m] (YCB: 2–25 cm).
MIN_EXTENT = 0.02
MAX_EXTENT = 0.25


@dataclass(frozen=True, eq=False)
class ObjectInstance:
    """One object: a closed mesh in its canonical frame plus how it looks.

    Parameters
    ----------
    mesh : trimesh.Trimesh
        Canonical-frame mesh [m], bounding-box centre at the origin, main axis +z.
    family : str
        Family name (a key of :data:`FAMILIES`, or ``"mesh_folder"`` for loaded files).
    instance_id : str
        Unique, stable name: ``"<family>-<seed as 16 hex digits>"`` for procedural objects,
        ``"<folder>/<file name>"`` for loaded meshes.
    params : dict
        The sampled dimensions [m], angles [rad] and choices, JSON-serialisable. Bowls and
        mugs add ``cavity_point``: a canonical-frame point inside the cavity (outside the mesh).
    appearance : Appearance
        Colours and pattern; ``appearance.face_parts`` indexes this mesh's faces.
    """

    mesh: trimesh.Trimesh
    family: str
    instance_id: str
    params: dict = field(default_factory=dict)
    appearance: Appearance = field(default_factory=lambda: Appearance.plain((0.6, 0.6, 0.6)))

    @property
    def extent(self) -> float:
        """Largest side of the bounding box [m]."""
        return float(self.mesh.extents.max())


# --------------------------------------------------------------------------- families
FamilyBuilder = Callable[
    [np.random.Generator], tuple[trimesh.Trimesh, np.ndarray, dict, Appearance]
]

# Explicit table of builders: a plain mapping, not a registration mechanism.
FAMILIES: dict[str, FamilyBuilder] = {
    "can": fam.build_can,
    "box": fam.build_box,
    "bottle": fam.build_bottle,
    "fruit": fam.build_fruit,
    "superquadric": fam.build_superquadric,
    "banana": fam.build_banana,
    "bowl": fam.build_bowl,
    "mug": fam.build_mug,
    "screwdriver": tools.build_screwdriver,
    "hammer": tools.build_hammer,
    "utensil": tools.build_utensil,
    "clamp": tools.build_clamp,
}
FAMILY_NAMES = tuple(FAMILIES)


def object_seed(base_seed: int, family: str, index: int) -> int:
    """The per-object seed of object ``index`` of ``family`` in a set drawn with ``base_seed``.

    Mixes the family name by CRC32 (stable across processes and Python versions) so adding a
    family never changes the objects of another.
    """
    if index < 0:
        raise ValueError(f"index must be ≥ 0, got {index}")
    ss = np.random.SeedSequence([int(base_seed), zlib.crc32(family.encode()), int(index)])
    return int(ss.generate_state(1, dtype=np.uint64)[0])  # 64 bits: no collisions in practice


def make_object(family: str, seed: int) -> ObjectInstance:
    """Build one procedural object.

    Parameters
    ----------
    family : str
        One of :data:`FAMILY_NAMES`.
    seed : int
        Non-negative seed; fixes every random choice.

    Returns
    -------
    ObjectInstance
        Mesh centred at its bounding-box centre, largest extent in [MIN_EXTENT, MAX_EXTENT].
    """
    if family not in FAMILIES:
        raise ValueError(f"unknown family {family!r}; choose from {FAMILY_NAMES}")
    if int(seed) != seed or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    rng = np.random.default_rng(int(seed))
    mesh, _, params, appearance = FAMILIES[family](rng)  # face parts live in appearance
    centre = mesh.bounds.mean(axis=0)
    mesh = trimesh.Trimesh(mesh.vertices - centre, mesh.faces, process=False)
    params = dict(params)
    if "cavity_point" in params:
        params["cavity_point"] = (np.asarray(params["cavity_point"]) - centre).tolist()
    # A guard, not the size model: the builders' ranges already keep extents in range.
    ext = float(mesh.extents.max())
    if not MIN_EXTENT <= ext <= MAX_EXTENT:
        s = float(np.clip(ext, MIN_EXTENT, MAX_EXTENT) / ext)
        mesh = trimesh.Trimesh(mesh.vertices * s, mesh.faces, process=False)
        params["rescale"] = s
        if "cavity_point" in params:
            params["cavity_point"] = (np.asarray(params["cavity_point"]) * s).tolist()
    params["seed"] = int(seed)
    return ObjectInstance(
        mesh=mesh,
        family=family,
        instance_id=f"{family}-{int(seed):016x}",
        params=params,
        appearance=appearance,
    )


def rebuild_object(meta: dict) -> ObjectInstance | None:
    """The procedural object a sample's ``meta["object"]`` names; None for a loaded mesh
    (``catalog.rebuild_object`` rebuilds both)."""
    family, instance_id = meta["family"], meta["instance_id"]
    if family not in FAMILIES:
        return None
    return make_object(family, int(instance_id.rsplit("-", 1)[1], 16))
