"""Tiny on-the-fly datasets of analytic SDFs, and a tiny VAE experiment config factory."""

import numpy as np
import pytest
import torch

from physgen_ros.data.storage import write_shard
from physgen_ros.geometry.grid import voxel_centers
from physgen_ros.train.config import load_config
from physgen_ros.train.vae import VAETrainConfig

R = 64


def sphere_sdf(center, radius, res=R):
    """Exact sphere SDF in normalised grid units, [z, y, x]."""
    return np.linalg.norm(voxel_centers(res) - np.asarray(center), axis=-1) - radius


def box_sdf(center, half, res=R):
    """Exact box SDF (axis-aligned), in normalised grid units, [z, y, x]."""
    q = np.abs(voxel_centers(res) - np.asarray(center)) - np.asarray(half)
    outside = np.linalg.norm(np.maximum(q, 0.0), axis=-1)
    return outside + np.minimum(q.max(axis=-1), 0.0)


def _objects(rng, n):
    for i in range(n):
        c = rng.uniform(-0.2, 0.2, 3)
        if i % 2:
            yield box_sdf(c, rng.uniform(0.2, 0.45, 3))
        else:
            yield sphere_sdf(c, rng.uniform(0.25, 0.5))


def write_sdf_dataset(root, seed, n_objects, n_grasps):
    """Shard 0: object-only samples; shard 1: "grasp" samples with a hand SDF too."""
    rng = np.random.default_rng(seed)
    objs = [s.astype(np.float16) for s in _objects(rng, n_objects + n_grasps)]
    write_shard(root, 0, (({"object_sdf": o}, {"id": i}) for i, o in enumerate(objs[:n_objects])))
    grasps = []
    for j, o in enumerate(objs[n_objects:]):
        hand = box_sdf(rng.uniform(-0.5, 0.5, 3), (0.4, 0.1, 0.1)).astype(np.float16)
        grasps.append(({"object_sdf": o, "hand_sdf": hand}, {"id": n_objects + j}))
    write_shard(root, 1, grasps)
    return root


@pytest.fixture(autouse=True)
def one_thread():
    """One intra-op thread: on the shared, oversubscribed cores, multi-threaded 3D convs of
    these tiny models run ~20× slower than single-threaded ones."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="session")
def shapes():
    """The analytic SDFs, for tests (conftest helpers are not importable by test modules)."""
    return sphere_sdf, box_sdf


@pytest.fixture(scope="session")
def datasets(tmp_path_factory):
    """(train folder, val folder): 4 objects + 2 grasps (8 SDFs), and 2 + 1 (4 SDFs)."""
    base = tmp_path_factory.mktemp("sdf_data")
    return (
        write_sdf_dataset(base / "train", 0, 4, 2),
        write_sdf_dataset(base / "val", 1, 2, 1),
    )


@pytest.fixture
def make_cfg(datasets, tmp_path):
    """Tiny VAE at 16³ (64³ data pooled ×4) on the tiny datasets; extra dotted overrides on top."""

    def make(*overrides, out=None):
        base = [
            f"out={out or tmp_path / 'run'}",
            f"data.train=[{datasets[0]}]",
            f"data.val=[{datasets[1]}]",
            "data.batch_size=2",
            "data.val_examples=4",
            "model.preset=tiny",
            "model.resolution=16",
            "optim.lr=1e-3",
            "optim.ema_decay=0.9",
            "schedule.warmup=0",
            "schedule.log_every=1",
            "schedule.save_every=0",
            "schedule.val_every=0",
        ]
        return load_config(VAETrainConfig, None, [*base, *overrides])

    return make
