"""Sharded sample storage: compressed ``.npz`` shards + JSON sidecars, read lazily.

Layout of a dataset folder::

    DIR/dataset.json            what made it (kind, seed, sizes, generator arguments)
    DIR/shard_00000.npz         arrays of every sample in the shard, keys "<sample>/<name>"
    DIR/shard_00000.json        per-sample metadata (JSON), written after the .npz

Compact SDFs (``write_shard(..., sdf_keys=...)``, ``physgen data generate --compact``): an
SDF cube is stored as ``"<sample>/<name>@dq13"``, int16 multiples of 2⁻¹³ (normalised units:
0.004 voxel at R = 64) differenced along x. An SDF changes by at most one voxel per voxel, so
the differences are small integers that deflate packs ~3× tighter than float16 (measured on
grasp scenes: 347 → ~115 kB per object SDF). Readers see the float16 cube under ``<name>``
(:func:`decode_array`); the rounding (≤ 2⁻¹⁴) is far below float16's own step in the far
field and below every loss's resolution.

A shard is complete when its ``.json`` sidecar exists; both files are written to a temporary
name and renamed, so a killed run leaves no half shard behind and a rerun resumes by skipping
complete shards. Shards are independent units of work (``--shard i/N`` machines each take
the shards ``k`` with ``k % N == i``), so no coordinator is needed.
"""

from __future__ import annotations

import io
import json
import os
import zipfile
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
from torch.utils.data import Dataset

SHARD_PATTERN = "shard_{:05d}"
DATASET_FILE = "dataset.json"


SDF_CODEC = "@dq13"
SDF_QUANTUM = 2.0**-13


def encode_sdf(sdf: np.ndarray) -> np.ndarray:
    """SDF cube (any float dtype, normalised units, ``|S| < 4``) → int16 x-differences."""
    q = np.round(np.asarray(sdf, dtype=np.float64) / SDF_QUANTUM)
    if np.abs(q).max(initial=0) > 32767:
        raise ValueError("SDF values beyond ±4 (normalised units) do not fit the compact codec")
    d = np.diff(q.astype(np.int32), axis=-1, prepend=0)
    if np.abs(d).max(initial=0) > 32767:
        raise ValueError("SDF steps beyond ±4 per voxel do not fit the compact codec")
    return d.astype(np.int16)


def decode_sdf(code: np.ndarray) -> np.ndarray:
    """Inverse of :func:`encode_sdf`: the float16 cube."""
    q = np.cumsum(np.asarray(code, dtype=np.int32), axis=-1)
    return (q * SDF_QUANTUM).astype(np.float16)


def decode_array(stored_name: str, value: np.ndarray) -> tuple[str, np.ndarray]:
    """A stored array name and value → the logical name and the array readers expect."""
    name = logical_name(stored_name)
    return name, (decode_sdf(value) if name != stored_name else value)


def logical_name(stored_name: str) -> str:
    """The name readers see for a stored array name (codec suffix removed)."""
    return stored_name[: -len(SDF_CODEC)] if stored_name.endswith(SDF_CODEC) else stored_name


def shard_paths(root: str | Path, shard: int) -> tuple[Path, Path]:
    """The ``.npz`` and ``.json`` paths of shard ``shard`` in ``root``."""
    stem = Path(root) / SHARD_PATTERN.format(shard)
    return stem.with_suffix(".npz"), stem.with_suffix(".json")


def shard_is_complete(root: str | Path, shard: int) -> bool:
    """True when the shard's sidecar exists (it is written last)."""
    npz, meta = shard_paths(root, shard)
    return npz.is_file() and meta.is_file()


# Deflate level of the shards. Measured on one 48-sample compact grasp shard: level 6 (zlib's
# default, used before) 5.8 s and 19.3 MB, level 1 1.95 s and 22.3 MB, i.e. ~10 % of a grasp
# object's generation time for 15 % more disk. Readers do not care; equal arrays still give
# equal bytes.
DEFLATE_LEVEL = 1


def _write_npz(path: Path, arrays: Mapping[str, np.ndarray]) -> None:
    """``np.savez_compressed`` with fixed zip timestamps, so equal arrays give equal bytes."""
    with zipfile.ZipFile(
        path, "w", compression=zipfile.ZIP_DEFLATED, compresslevel=DEFLATE_LEVEL
    ) as zf:
        for name, arr in arrays.items():
            info = zipfile.ZipInfo(f"{name}.npy", date_time=(1980, 1, 1, 0, 0, 0))
            info.compress_type = zipfile.ZIP_DEFLATED
            buf = io.BytesIO()
            np.lib.format.write_array(buf, np.ascontiguousarray(arr), allow_pickle=False)
            zf.writestr(info, buf.getvalue(), compresslevel=DEFLATE_LEVEL)


def write_shard(
    root: str | Path,
    shard: int,
    samples: Iterable[tuple[Mapping[str, np.ndarray], dict]],
    sdf_keys: Iterable[str] = (),
) -> int:
    """Write one shard atomically; return the number of samples written.

    Parameters
    ----------
    root : path
        Dataset folder (created if missing).
    shard : int
        Shard number.
    samples : iterable of (arrays, metadata)
        ``arrays`` maps names to numpy arrays (stored with their dtype); ``metadata`` must be
        JSON-serialisable.
    sdf_keys : iterable of str
        Array names stored with the compact SDF codec (:func:`encode_sdf`).
    """
    sdf_keys = frozenset(sdf_keys)
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    arrays: dict[str, np.ndarray] = {}
    metas: list[dict] = []
    for i, (arrs, meta) in enumerate(samples):
        for name, value in arrs.items():
            if "/" in name:
                raise ValueError(f"array name {name!r} must not contain '/'")
            if name in sdf_keys:
                arrays[f"{i}/{name}{SDF_CODEC}"] = encode_sdf(value)
            else:
                arrays[f"{i}/{name}"] = np.asarray(value)
        metas.append(meta)
    npz, sidecar = shard_paths(root, shard)
    # Temporary names per process: two writers of one shard (two encoders of one folder, say)
    # each replace with a whole file of their own; the content is the same.
    tmp_npz = npz.with_name(f"{npz.stem}.{os.getpid()}.tmp.npz")
    _write_npz(tmp_npz, arrays)
    os.replace(tmp_npz, npz)
    tmp_meta = sidecar.with_name(f"{sidecar.stem}.{os.getpid()}.json.tmp")
    tmp_meta.write_text(json.dumps({"shard": shard, "samples": metas}))
    os.replace(tmp_meta, sidecar)
    return len(metas)


def write_dataset_info(root: str | Path, info: dict, added: Mapping[str, Any] | None = None
                       ) -> None:
    """Write (or check against) ``dataset.json``: a rerun must use the same arguments.

    ``added`` holds arguments introduced after some folders were written, with the value that
    such a folder implies (e.g. ``{"compact": False}``).
    """
    path = Path(root) / DATASET_FILE
    Path(root).mkdir(parents=True, exist_ok=True)
    if path.is_file():
        old = {**(added or {}), **json.loads(path.read_text())}
        if old != json.loads(json.dumps(info)):
            raise ValueError(
                f"{path} was written with different arguments; use a new folder or the same "
                f"arguments to resume (was {old}, now {info})"
            )
        return
    path.write_text(json.dumps(info, indent=2))


class ShardedDataset(Dataset):
    """All complete shards of a folder as one indexable dataset, loaded lazily.

    ``ds[i]`` returns ``(arrays: dict[str, ndarray], metadata: dict)``. Only the sidecars are
    read at construction; a shard's ``.npz`` is opened on first access (one open shard is
    cached per worker, which suits shard-ordered or shard-local sampling).
    """

    def __init__(self, root: str | Path) -> None:
        self.root = Path(root)
        if not self.root.is_dir():
            raise FileNotFoundError(f"dataset folder not found: {self.root}")
        self.info = (
            json.loads((self.root / DATASET_FILE).read_text())
            if (self.root / DATASET_FILE).is_file()
            else {}
        )
        self._index: list[tuple[int, int]] = []
        self._meta: list[dict] = []
        for sidecar in sorted(self.root.glob("shard_*.json")):
            shard = int(sidecar.stem.split("_")[1])
            if not shard_paths(self.root, shard)[0].is_file():
                continue
            metas = json.loads(sidecar.read_text())["samples"]
            self._index += [(shard, i) for i in range(len(metas))]
            self._meta += metas
        if not self._index:
            raise ValueError(f"no complete shards in {self.root}")
        self._open: tuple[int, Any] | None = None

    def __len__(self) -> int:
        return len(self._index)

    def metadata(self, idx: int) -> dict:
        """Metadata of sample ``idx`` without touching its arrays."""
        return self._meta[idx]

    def locate(self, idx: int) -> tuple[int, int]:
        """``(shard number, row in that shard)`` of sample ``idx``."""
        return self._index[idx]

    def __getitem__(self, idx: int) -> tuple[dict[str, np.ndarray], dict]:
        if not -len(self) <= idx < len(self):
            raise IndexError(f"sample {idx} out of range for {len(self)} samples")
        shard, i = self._index[idx]
        if self._open is None or self._open[0] != shard:
            self._open = (shard, np.load(shard_paths(self.root, shard)[0]))
        npz = self._open[1]
        prefix = f"{i}/"
        arrays = dict(
            decode_array(k[len(prefix) :], npz[k]) for k in npz.files if k.startswith(prefix)
        )
        return arrays, self._meta[idx]
