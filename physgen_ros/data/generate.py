"""``physgen data generate``: build a dataset folder of grasp or pretraining samples.

One shard per object: shard ``k`` holds every sample of object ``k`` of the object list (its
grasps × views, or its views). Everything in a shard is drawn from seeds derived from
(``seed``, ``k``), so a shard's bytes depend neither on which machine nor on which worker
made it: ``--shard i/N`` machines each take the shards with ``k % N == i`` and together write
the same dataset one machine would. Complete shards are skipped, so a killed run resumes.

Generation runs torch single-threaded per worker (``workers`` processes use the cores), which
also keeps floating-point reductions, hence bytes, independent of the worker count.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import warnings
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from physgen_ros.data.catalog import (
    PROTECTED_TEST_OBJECTS,
    load_mesh_folder,
    procedural_objects,
)
from physgen_ros.data.grasps import GraspConfig, synthesize_grasps
from physgen_ros.data.samples import SampleConfig, grasp_samples, pretrain_samples
from physgen_ros.data.shapes import ObjectInstance
from physgen_ros.data.storage import shard_is_complete, write_dataset_info, write_shard
from physgen_ros.geometry.posed_sdf import DEFAULT_SCENE_PAD_M, build_object_volume

KINDS = ("pretrain", "grasp")
GRASP_ATTEMPTS = 3
SPLITS = ("train", "test", "test_unseen_families", "test_unseen_instances")
MESH_SPLITS = ("all", "train", "val")
# The real-shape validation split: every tenth file of a folder by name, from the sixth on
# (so 126 files hold out 13, 43 hold out 4). By index rather than by a hash of the name so
# that it is exactly a tenth of each folder; the folders are read-only, so the split is fixed.
MESH_VAL_EVERY, MESH_VAL_OFFSET = 10, 5


@dataclass(frozen=True)
class GenerateConfig:
    """Arguments of one dataset (stored in ``dataset.json``; a resume must match them)."""

    kind: str
    objects: int
    views: int
    seed: int = 0
    grasps_per_object: int = 10
    split: str = "train"
    mesh_folder: str | None = None
    mesh_split: str = "all"  # MESH_SPLITS: a mesh folder's files, its training part, its tenth
    hand: str = "icub_left_hand_mk3"
    compact: bool = False  # SDFs through storage.encode_sdf (training sets; ~3x smaller)
    sample: SampleConfig = field(default_factory=SampleConfig)
    grasp: GraspConfig = field(default_factory=GraspConfig)

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"kind must be one of {KINDS}, got {self.kind!r}")
        if self.split not in SPLITS:
            raise ValueError(f"split must be one of {SPLITS}, got {self.split!r}")
        if self.objects < 1:
            raise ValueError(f"objects must be ≥ 1, got {self.objects}")
        if self.views < 1:
            raise ValueError(f"views must be ≥ 1, got {self.views}")
        if self.grasps_per_object < 1:
            raise ValueError(f"grasps per object must be ≥ 1, got {self.grasps_per_object}")
        if self.seed < 0:
            raise ValueError(f"seed must be ≥ 0, got {self.seed}")
        if self.mesh_folder is not None and not Path(self.mesh_folder).is_dir():
            raise ValueError(f"mesh folder not found: {self.mesh_folder}")
        if self.mesh_split not in MESH_SPLITS:
            raise ValueError(f"mesh split must be one of {MESH_SPLITS}, got {self.mesh_split!r}")
        if self.mesh_split != "all" and self.mesh_folder is None:
            raise ValueError("a mesh split needs a mesh folder")

    def to_dict(self) -> dict:
        return asdict(self)


def parse_shard(text: str) -> tuple[int, int]:
    """``"i/N"`` → (i, N) with 0 ≤ i < N."""
    try:
        i, n = (int(p) for p in text.split("/"))
    except ValueError:
        raise ValueError(f"--shard must look like i/N (e.g. 0/4), got {text!r}") from None
    if n < 1 or not 0 <= i < n:
        raise ValueError(f"--shard {text}: need 0 ≤ i < N")
    return i, n


def mesh_split(objects: list, part: str) -> list:
    """A mesh folder's objects (sorted by file name) → its ``part`` of :data:`MESH_SPLITS`:
    ``"val"`` is every :data:`MESH_VAL_EVERY`-th from index :data:`MESH_VAL_OFFSET`,
    ``"train"`` the rest, ``"all"`` everything."""
    if part not in MESH_SPLITS:
        raise ValueError(f"mesh split must be one of {MESH_SPLITS}, got {part!r}")
    if part == "all":
        return list(objects)
    val = part == "val"
    return [o for i, o in enumerate(objects) if (i % MESH_VAL_EVERY == MESH_VAL_OFFSET) == val]


def object_list(cfg: GenerateConfig) -> list[ObjectInstance | object]:
    """The dataset's objects in shard order (ObjectSpec for procedural ones, built lazily;
    :func:`catalog.procedural_objects`)."""
    if cfg.mesh_folder is not None:
        objs = mesh_split(load_mesh_folder(cfg.mesh_folder, seed=cfg.seed), cfg.mesh_split)
        return objs[: cfg.objects]
    if cfg.split == "test" and cfg.objects > PROTECTED_TEST_OBJECTS:
        warnings.warn(
            f"a test split of {cfg.objects} > {PROTECTED_TEST_OBJECTS} objects may share "
            "objects with training sets (catalog.PROTECTED_TEST_OBJECTS)", stacklevel=2
        )
    return list(procedural_objects(cfg.split, cfg.objects, cfg.seed))


_WORKER: dict = {}


def _worker_init(cfg: GenerateConfig) -> None:
    torch.set_num_threads(1)
    from physgen_ros.hand.model import HandModel
    from physgen_ros.touch.sensor_file import load_sensor_file

    hand = HandModel.from_description(cfg.hand)
    sensors_file = hand.description.sensors_path() if hand.description is not None else None
    if sensors_file is None:
        raise ValueError(f"hand {cfg.hand!r} has no sensor file: grasp samples need taxels")
    _WORKER.update(cfg=cfg, hand=hand, sensors=load_sensor_file(sensors_file))


def _make_shard(job: tuple[int, object, str]) -> tuple[int, int]:
    """Generate and write shard ``k``; return (k, samples written)."""
    k, item, out = job
    cfg: GenerateConfig = _WORKER["cfg"]
    obj = item if isinstance(item, ObjectInstance) else item.build()
    rng = np.random.default_rng([cfg.seed, k, 0x5A3])
    # The volume must cover the sample grids: the whole hand–object scene for grasps; for
    # pretraining grids (object only, scaled down by s ≥ 0.5) one object size around it.
    if cfg.kind == "grasp":
        pad, res = DEFAULT_SCENE_PAD_M, cfg.sample.volume_resolution
    else:
        pad, res = float(obj.mesh.extents.max()), cfg.sample.pretrain_volume_resolution
    volume = build_object_volume(obj.mesh.vertices, obj.mesh.faces, pad, resolution=res)
    if cfg.kind == "pretrain":
        samples = list(pretrain_samples(obj, volume, cfg.views, rng, cfg.sample))
    else:
        hand, sensors = _WORKER["hand"], _WORKER["sensors"]
        grasp_cfg = GraspConfig(**{**asdict(cfg.grasp), "max_grasps": cfg.grasps_per_object})
        grasps = []
        for attempt in range(GRASP_ATTEMPTS):  # a fresh batch of candidates per attempt
            grasps = synthesize_grasps(
                hand,
                sensors,
                obj.mesh,
                seed=(cfg.seed * 100003 + k) * GRASP_ATTEMPTS + attempt,
                cfg=grasp_cfg,
                volume=volume.volume,
            )
            if grasps:
                break
        if not grasps:
            warnings.warn(f"{obj.instance_id}: no valid grasp; shard {k} is empty", stacklevel=1)
        samples = []
        for g, grasp in enumerate(grasps):
            samples += grasp_samples(
                obj, volume, grasp, g, hand, sensors, cfg.views, rng, cfg.sample
            )
    sdf_keys = ("object_sdf", "hand_sdf") if cfg.compact else ()
    return k, write_shard(out, k, samples, sdf_keys=sdf_keys)


def generate(
    cfg: GenerateConfig,
    out: str | Path,
    shard: tuple[int, int] = (0, 1),
    workers: int | None = None,
    progress: bool = True,
) -> dict:
    """Generate (or resume) this machine's shards of the dataset; return a summary."""
    out = Path(out)
    write_dataset_info(out, cfg.to_dict(), added={"compact": False, "mesh_split": "all"})
    i, n = shard
    objects = object_list(cfg)
    todo = [
        (k, o, str(out))
        for k, o in enumerate(objects)
        if k % n == i and not shard_is_complete(out, k)
    ]
    workers = max(1, min(workers or os.cpu_count() or 1, len(todo) or 1))
    written = 0
    bar = tqdm(total=len(todo), desc=f"{cfg.kind} shards", unit="obj", disable=not progress)
    if workers == 1:
        _worker_init(cfg)
        for job in todo:
            written += _make_shard(job)[1]
            bar.update()
    else:
        ctx = mp.get_context("spawn")  # no forked torch/embree state
        with ctx.Pool(workers, initializer=_worker_init, initargs=(cfg,)) as pool:
            for _, count in pool.imap_unordered(_make_shard, todo):
                written += count
                bar.update()
    bar.close()
    return {
        "out": str(out),
        "shards_done": len(todo),
        "samples_written": written,
        "shards_total": len(objects),
        "workers": workers,
    }
