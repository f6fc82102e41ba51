"""Sharded storage: atomic shards, lazy reads, dtype preservation, resume checks."""

import numpy as np
import pytest

from physgen_ros.data.storage import (
    ShardedDataset,
    decode_sdf,
    encode_sdf,
    shard_is_complete,
    shard_paths,
    write_dataset_info,
    write_shard,
)


def _samples(n, offset=0):
    for i in range(n):
        sdf = np.full((4, 4, 4), i + offset, np.float16)
        yield {"sdf": sdf, "image": np.zeros((2, 2, 3), np.uint8) + i}, {"id": i + offset}


def test_write_and_read_back(tmp_path):
    assert write_shard(tmp_path, 0, _samples(3)) == 3
    assert write_shard(tmp_path, 1, _samples(2, offset=10)) == 2
    assert shard_is_complete(tmp_path, 0) and not shard_is_complete(tmp_path, 2)
    assert not list(tmp_path.glob("*.tmp*"))
    ds = ShardedDataset(tmp_path)
    assert len(ds) == 5
    arrays, meta = ds[4]
    assert meta == {"id": 11} and ds.metadata(1) == {"id": 1}
    assert arrays["sdf"].dtype == np.float16 and (arrays["sdf"] == 11).all()
    assert arrays["image"].dtype == np.uint8 and set(arrays) == {"sdf", "image"}
    with pytest.raises(IndexError):
        ds[5]


def test_incomplete_shards_are_ignored(tmp_path):
    write_shard(tmp_path, 0, _samples(2))
    npz, _ = shard_paths(tmp_path, 1)
    npz.write_bytes(b"half-written")  # a killed run: the .npz without its sidecar
    ds = ShardedDataset(tmp_path)
    assert len(ds) == 2 and not shard_is_complete(tmp_path, 1)


def test_dataset_info_guards_resume(tmp_path):
    write_dataset_info(tmp_path, {"kind": "grasp", "seed": 1})
    write_dataset_info(tmp_path, {"kind": "grasp", "seed": 1})  # same arguments: fine
    with pytest.raises(ValueError, match="different arguments"):
        write_dataset_info(tmp_path, {"kind": "grasp", "seed": 2})


def test_bad_inputs(tmp_path):
    with pytest.raises(FileNotFoundError, match="dataset folder not found"):
        ShardedDataset(tmp_path / "missing")
    with pytest.raises(ValueError, match="no complete shards"):
        ShardedDataset(tmp_path)
    with pytest.raises(ValueError, match="must not contain '/'"):
        write_shard(tmp_path, 0, [({"a/b": np.zeros(1)}, {})])


def _sphere_sdf(res=64, radius=0.4):
    c = (np.arange(res) + 0.5) / res * 2 - 1
    z, y, x = np.meshgrid(c, c, c, indexing="ij")
    return (np.sqrt(x**2 + y**2 + z**2) - radius).astype(np.float16)


def test_compact_sdf_codec_round_trips_within_its_quantum(tmp_path):
    sdf = _sphere_sdf()
    code = encode_sdf(sdf)
    assert code.dtype == np.int16
    back = decode_sdf(code)
    assert back.dtype == np.float16
    # quantisation (2^-14) plus float16's own rounding of the result
    err = np.abs(back.astype(np.float64) - sdf.astype(np.float64))
    assert err.max() <= 2.0**-14 + np.abs(sdf.astype(np.float64)).max() * 2.0**-11
    with pytest.raises(ValueError, match="do not fit"):
        encode_sdf(np.full((4, 4, 4), 5.0))


def test_compact_shards_read_as_float16_under_their_names_and_are_smaller(tmp_path):
    sdf = _sphere_sdf()
    samples = [({"object_sdf": sdf, "mask": np.ones((8, 8), np.uint8)}, {"id": 0})]
    write_shard(tmp_path / "plain", 0, samples)
    write_shard(tmp_path / "compact", 0, samples, sdf_keys=("object_sdf",))
    plain, compact = ShardedDataset(tmp_path / "plain"), ShardedDataset(tmp_path / "compact")
    a, b = plain[0][0], compact[0][0]
    assert set(a) == set(b) == {"object_sdf", "mask"}
    assert b["object_sdf"].dtype == np.float16
    assert np.abs(a["object_sdf"].astype(np.float32) - b["object_sdf"]).max() < 1e-3
    size = [shard_paths(tmp_path / k, 0)[0].stat().st_size for k in ("plain", "compact")]
    assert size[1] < 0.6 * size[0]


def test_added_arguments_resume_folders_written_before_them(tmp_path):
    write_dataset_info(tmp_path, {"kind": "grasp"})
    write_dataset_info(tmp_path, {"kind": "grasp", "compact": False}, added={"compact": False})
    with pytest.raises(ValueError, match="different arguments"):
        write_dataset_info(tmp_path, {"kind": "grasp", "compact": True}, added={"compact": False})
