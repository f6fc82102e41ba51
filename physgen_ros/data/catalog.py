"""Object sets: procedural train/test splits and user mesh folders.

Split (the paper tests on YCB objects never seen in training; :class:`SplitConfig`):

- **held-out families** — every instance of ``test_families`` is test-only. The defaults are
  ``mug`` (a concave cup with a handle loop), ``banana`` (a curved elongated organic shape) and
  ``hammer`` (a T-shaped handle + head). Their building blocks appear in training families
  (bowls teach concavity, fruit organic surfaces, screwdrivers and utensils handles, boxes and
  clamps blocky parts), but their whole shapes never do — as the YCB test objects relate to
  the paper's GSO training set — and all three have YCB counterparts (025, 011, 048);
- **held-out instances** — a fixed fraction of the instances of every other family.

Which instances are held out depends on how many are drawn per family (a permutation of
``range(n)``), and datasets of different sizes draw different ``n``: without the rule below a
60-object training set held 7 of the 8 unseen-instance objects of the 24-object test set.
So the training split also leaves out every instance that a test split of up to
``PROTECTED_TEST_OBJECTS`` objects (:func:`procedural_objects`) can hold, whatever its
size; the test splits themselves are unchanged, so every test set keeps its objects.

Everything is fixed by ``SplitConfig.seed``: object seeds come from (seed, family, index)
through ``shapes.object_seed``, so a split is the same in every process.
"""

from __future__ import annotations

import functools
import hashlib
import warnings
import zlib
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import trimesh

from physgen_ros.data.appearance import Appearance, random_appearance
from physgen_ros.data.shapes import FAMILY_NAMES, ObjectInstance, make_object, object_seed
from physgen_ros.data.shapes import rebuild_object as rebuild_procedural

MESH_SUFFIXES = (".obj", ".stl", ".ply", ".glb", ".gltf", ".off")
DEFAULT_TEST_FAMILIES = ("mug", "banana", "hammer")
# Test sets (split "test") of up to this many procedural objects share no object with any
# training set. The project's test sets have 24 and 40; the price is ~10 % fewer training
# instances per family.
PROTECTED_TEST_OBJECTS = 80


# --------------------------------------------------------------------------- splits
@dataclass(frozen=True)
class SplitConfig:
    """Which procedural objects are train and which test.

    Parameters
    ----------
    seed : int
        Fixes every object and the instance split.
    instances_per_family : int
        Objects drawn per family (indices 0 … n − 1).
    test_families : tuple of str
        Families held out entirely (test only).
    test_fraction : float
        Fraction of each remaining family's instances held out for testing, in [0, 1).
    families : tuple of str
        Families to draw from (default: all).
    """

    seed: int = 0
    instances_per_family: int = 100
    test_families: tuple[str, ...] = DEFAULT_TEST_FAMILIES
    test_fraction: float = 0.1
    families: tuple[str, ...] = FAMILY_NAMES

    def __post_init__(self) -> None:
        unknown = sorted(set(self.families) - set(FAMILY_NAMES))
        if unknown:
            raise ValueError(f"unknown families {unknown}; choose from {FAMILY_NAMES}")
        not_drawn = sorted(set(self.test_families) - set(self.families))
        if not_drawn:
            raise ValueError(f"test_families {not_drawn} are not among families")
        if set(self.families) <= set(self.test_families):
            raise ValueError("every family is held out: nothing is left to train on")
        n = self.instances_per_family
        if int(n) != n or n < 1:
            raise ValueError(f"instances_per_family must be ≥ 1, got {self.instances_per_family}")
        if not 0.0 <= self.test_fraction < 1.0:
            raise ValueError(f"test_fraction must lie in [0, 1), got {self.test_fraction}")
        if int(self.seed) != self.seed or self.seed < 0:
            raise ValueError(f"seed must be a non-negative integer, got {self.seed}")


@dataclass(frozen=True)
class ObjectSpec:
    """A procedural object by name: cheap to list, built on demand with :meth:`build`."""

    family: str
    index: int
    seed: int

    @property
    def instance_id(self) -> str:
        """Same id as the built ``ObjectInstance.instance_id``."""
        return f"{self.family}-{self.seed:016x}"

    def build(self) -> ObjectInstance:
        """The object (a few ms)."""
        return make_object(self.family, self.seed)


@dataclass(frozen=True)
class ObjectSplit:
    """Train and test object lists; ``test`` = unseen families + unseen instances."""

    train: tuple[ObjectSpec, ...]
    test_unseen_families: tuple[ObjectSpec, ...]
    test_unseen_instances: tuple[ObjectSpec, ...]

    @property
    def test(self) -> tuple[ObjectSpec, ...]:
        return self.test_unseen_families + self.test_unseen_instances


def _held_out_indices(cfg: SplitConfig, family: str, n: int) -> set[int]:
    """Instance indices of ``family`` held out when ``n`` instances are drawn."""
    # Own stream per family (salted): changing one family's count leaves the others alone.
    rng = np.random.default_rng([cfg.seed, zlib.crc32(family.encode()), 0x5EED])
    return set(rng.permutation(n)[: round(cfg.test_fraction * n)].tolist())


def _test_split_size(cfg: SplitConfig, n: int) -> int:
    """Objects in the "test" split when ``n`` instances per family are drawn."""
    held_families = len(cfg.test_families)
    return held_families * n + (len(cfg.families) - held_families) * round(cfg.test_fraction * n)


def _draw_size(cfg: SplitConfig, objects: int, enough) -> int:
    """Instances per family :func:`procedural_objects` draws: twice the even share, doubled
    until ``enough(n)``."""
    n = -(-objects // len(cfg.families)) * 2 + 2
    while not enough(n):
        n *= 2
    return n


@functools.lru_cache(maxsize=256)
def _protected_indices(cfg: SplitConfig, family: str) -> frozenset[int]:
    """Every index of ``family`` that a "test" split of ≤ PROTECTED_TEST_OBJECTS objects holds."""
    sizes = {
        _draw_size(cfg, k, functools.partial(_holds_at_least, cfg, k))
        for k in range(1, PROTECTED_TEST_OBJECTS + 1)
    }
    return frozenset().union(*(_held_out_indices(cfg, family, n) for n in sizes))


def _holds_at_least(cfg: SplitConfig, objects: int, n: int) -> bool:
    return _test_split_size(cfg, n) >= objects


def split_objects(config: SplitConfig | None = None) -> ObjectSplit:
    """Draw the procedural object set of ``config`` and split it (see the module docstring)."""
    cfg = SplitConfig() if config is None else config
    train, unseen_fam, unseen_inst = [], [], []
    n = int(cfg.instances_per_family)
    for family in cfg.families:
        specs = [ObjectSpec(family, i, object_seed(cfg.seed, family, i)) for i in range(n)]
        if family in cfg.test_families:
            unseen_fam += specs
            continue
        test_idx = _held_out_indices(cfg, family, n)
        protected = _protected_indices(replace(cfg, instances_per_family=1), family)
        for s in specs:
            if s.index in test_idx:
                unseen_inst.append(s)
            elif s.index not in protected:
                train.append(s)
    return ObjectSplit(tuple(train), tuple(unseen_fam), tuple(unseen_inst))


def procedural_objects(split: str, objects: int, seed: int = 0) -> list[ObjectSpec]:
    """The first ``objects`` procedural objects of ``split`` ("train", "test",
    "test_unseen_families", "test_unseen_instances"), family-interleaved (index 0 of every
    family, then index 1, …) so that the first N cover the families evenly.
    """
    base = SplitConfig(seed=seed)

    def enough(n: int) -> bool:
        return len(getattr(split_objects(replace(base, instances_per_family=n)), split)) >= objects

    n = _draw_size(base, objects, enough)
    specs = list(getattr(split_objects(replace(base, instances_per_family=n)), split))
    specs.sort(key=lambda s: (s.index, FAMILY_NAMES.index(s.family)))
    return specs[:objects]


# --------------------------------------------------------------------------- mesh folders
def _read_mesh(path: Path) -> trimesh.Trimesh:
    """One file as a single trimesh (scenes flattened with their transforms), colours kept."""
    try:
        loaded = trimesh.load(str(path))
    except Exception as exc:  # trimesh raises many types for broken files; report them as one
        raise ValueError(f"cannot read mesh file {path}: {type(exc).__name__}: {exc}") from exc
    geoms = loaded.dump() if isinstance(loaded, trimesh.Scene) else [loaded]
    meshes = [g for g in geoms if isinstance(g, trimesh.Trimesh) and len(g.faces)]
    if not meshes:
        raise ValueError(f"mesh file {path} holds no triangles (a point cloud or empty file?)")
    for m in meshes:
        if m.visual.kind == "texture":
            # Texture → per-vertex colours sampled at the UVs: coarse but renderer-cheap.
            m.visual = m.visual.to_color()
    mesh = meshes[0] if len(meshes) == 1 else trimesh.util.concatenate(meshes)
    if not np.isfinite(mesh.vertices).all():
        raise ValueError(f"mesh file {path} has NaN or infinite vertices")
    return mesh


def file_sha256(path: str | Path) -> str:
    """sha256 of a file's bytes (hex)."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def mesh_object_meta(obj: ObjectInstance) -> dict:
    """What a sample records of a mesh-folder object to rebuild exactly its ground truth: the
    file (relative to its folder), its sha256, the folder and the centring offset applied."""
    p = obj.params
    return {
        "family": obj.family,
        "instance_id": obj.instance_id,
        "file": Path(p["file"]).name,
        "folder": p["folder"],
        "sha256": p["sha256"],
        "offset": list(p["source_offset"]),
    }


def rebuild_object(meta: dict, mesh_folder: str | Path | None = None) -> ObjectInstance:
    """The object a sample's ``meta["object"]`` names, in its canonical frame.

    Procedural objects are regenerated from their seed; mesh-folder objects are read again
    from their file, checked against the recorded sha256 and centred by the recorded offset,
    so the ground truth is exactly the mesh the sample was rendered from.

    Parameters
    ----------
    meta : dict
        ``meta["object"]`` of a sample.
    mesh_folder : path, optional
        Where the mesh files are now, if the folder moved (default: the recorded folder).

    Raises
    ------
    FileNotFoundError
        A mesh file is missing (the message names it and the sha256 it must have).
    ValueError
        A mesh file changed since the dataset was made, or the sample records too little to
        rebuild its object (no mesh file and sha256 recorded: regenerate the dataset).
    """
    family = meta.get("family")
    if family != "mesh_folder":
        obj = rebuild_procedural(meta)
        if obj is None:
            raise ValueError(f"unknown object family {family!r} in {meta}")
        return obj
    if "file" not in meta or "sha256" not in meta:
        raise ValueError(
            f"object {meta.get('instance_id')!r}: the dataset records no mesh file and sha256 "
            "(an older dataset); regenerate it with physgen data generate --mesh-folder"
        )
    folder = Path(mesh_folder) if mesh_folder is not None else Path(meta["folder"])
    path = folder / meta["file"]
    if not path.is_file():
        raise FileNotFoundError(
            f"ground-truth mesh {path} of object {meta['instance_id']!r} not found (expected "
            f"sha256 {meta['sha256']}); pass --mesh-folder DIR if the folder moved"
        )
    sha = file_sha256(path)
    if sha != meta["sha256"]:
        raise ValueError(
            f"ground-truth mesh {path} changed since the dataset was made: sha256 {sha}, "
            f"expected {meta['sha256']}"
        )
    mesh = _read_mesh(path)
    canon = trimesh.Trimesh(mesh.vertices - np.asarray(meta["offset"]), mesh.faces, process=False)
    return ObjectInstance(mesh=canon, family="mesh_folder", instance_id=meta["instance_id"],
                          params={"file": str(path), "sha256": sha},
                          appearance=random_appearance(np.random.default_rng(0), 1, None,
                                                       ("plain",), float(mesh.extents.max())))


def load_mesh_folder(
    path: str | Path,
    min_extent: float = 0.005,
    max_extent: float = 1.0,
    warn_range: tuple[float, float] = (0.02, 0.30),
    seed: int = 0,
) -> list[ObjectInstance]:
    """Every mesh file in a folder (not recursive) as objects, sorted by file name.

    Files are in metres. Each mesh is moved so its bounding-box centre is the origin (the
    canonical frame of procedural objects); its orientation is kept. Meshes need not be
    watertight (the winding-number SDF handles open meshes); ``params["watertight"]`` says.

    Parameters
    ----------
    path : str or Path
        Folder with ``.obj .stl .ply .glb .gltf .off`` files (other files are ignored).
    min_extent, max_extent : float
        Largest-side limits [m]; outside them the file is rejected with ``ValueError`` (a
        mesh in millimetres is 1000× too large).
    warn_range : (float, float)
        Largest-side range [m] outside which a ``UserWarning`` is issued (plausible but
        unlike hand-held objects).
    seed : int
        Seeds the procedural appearance of meshes without colours (mixed with the file name).

    Returns
    -------
    list of ObjectInstance
        ``family = "mesh_folder"``, ``instance_id = "<folder name>/<file name>"``.

    Raises
    ------
    FileNotFoundError
        The folder does not exist.
    ValueError
        ``path`` is not a folder, holds no mesh files, a file is unreadable or empty, or a
        mesh's size is outside [min_extent, max_extent].
    """
    folder = Path(path)
    if not folder.exists():
        raise FileNotFoundError(f"mesh folder not found: {folder}")
    if not folder.is_dir():
        raise ValueError(f"not a folder: {folder}")
    if not 0 < min_extent < max_extent:
        raise ValueError(f"need 0 < min_extent < max_extent, got {min_extent}, {max_extent}")
    files = sorted(p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in MESH_SUFFIXES)
    if not files:
        raise ValueError(f"no mesh files ({', '.join(MESH_SUFFIXES)}) in {folder}")
    objects = []
    for file in files:
        mesh = _read_mesh(file)
        ext = float(mesh.extents.max())
        if not min_extent <= ext <= max_extent:
            raise ValueError(
                f"{file}: largest side {ext:.4g} m is outside [{min_extent}, {max_extent}] m; "
                "meshes must be in metres (millimetres would need a 0.001 scale)"
            )
        if not warn_range[0] <= ext <= warn_range[1]:
            warnings.warn(
                f"{file}: largest side {ext:.3f} m is unusual for a hand-held object "
                f"(expected {warn_range[0]}–{warn_range[1]} m)",
                stacklevel=2,
            )
        offset = mesh.bounds.mean(axis=0)
        colors = None
        if mesh.visual.kind == "vertex":
            colors = np.asarray(mesh.visual.vertex_colors, dtype=np.float64)[:, :3] / 255.0
        canon = trimesh.Trimesh(mesh.vertices - offset, mesh.faces, process=False)
        if colors is not None:
            appearance = Appearance(
                colors=np.full((1, 3), 0.5), vertex_colors=colors, noise_amplitude=0.0
            )
        else:
            rng = np.random.default_rng([seed, zlib.crc32(file.name.encode())])
            appearance = random_appearance(rng, 1, None, ("plain", "noise", "stripes"), ext)
        params = {
            "file": str(file),
            "folder": str(folder.resolve()),
            "sha256": file_sha256(file),
            "source_offset": offset.tolist(),
            "watertight": bool(canon.is_watertight),
            "has_colors": colors is not None,
        }
        objects.append(
            ObjectInstance(
                mesh=canon,
                family="mesh_folder",
                instance_id=f"{folder.name}/{file.name}",
                params=params,
                appearance=appearance,
            )
        )
    return objects
