"""Procedural families, appearances, mesh folders and the train/test split."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest
import trimesh

from physgen_ros.data.appearance import PATTERNS, Appearance
from physgen_ros.data.catalog import (
    PROTECTED_TEST_OBJECTS,
    SplitConfig,
    load_mesh_folder,
    procedural_objects,
    split_objects,
)
from physgen_ros.data.shapes import (
    FAMILY_NAMES,
    MAX_EXTENT,
    MIN_EXTENT,
    make_object,
    object_seed,
)

SEEDS = (0, 1, 7)


@pytest.mark.parametrize("family", FAMILY_NAMES)
def test_family_builds_valid_closed_meshes_in_size_range(family):
    for seed in SEEDS:
        obj = make_object(family, seed)
        m = obj.mesh
        assert obj.family == family and obj.instance_id == f"{family}-{seed:016x}"
        assert len(m.faces) > 0 and np.isfinite(m.vertices).all()
        assert MIN_EXTENT <= obj.extent <= MAX_EXTENT, (family, seed, m.extents)
        assert m.extents.min() >= 0.001  # even blades and utensils are ≥ 1 mm thick
        assert m.is_watertight and m.is_winding_consistent
        assert m.volume > 0  # outward normals
        # canonical frame: bounding-box centre at the origin
        np.testing.assert_allclose(m.bounds.mean(axis=0), 0.0, atol=1e-9)
        app = obj.appearance
        assert app.face_parts is None or len(app.face_parts) == len(m.faces)
        assert obj.params["seed"] == seed


@pytest.mark.parametrize("family", FAMILY_NAMES)
def test_same_seed_same_bytes_other_seed_other_mesh(family):
    a, b, c = make_object(family, 3), make_object(family, 3), make_object(family, 4)
    assert a.mesh.vertices.tobytes() == b.mesh.vertices.tobytes()
    assert a.mesh.faces.tobytes() == b.mesh.faces.tobytes()
    assert a.params == b.params
    parts_a, parts_b = a.appearance.face_parts, b.appearance.face_parts
    assert (parts_a is None) == (parts_b is None)
    if parts_a is not None:
        assert parts_a.tobytes() == parts_b.tobytes()
    np.testing.assert_array_equal(a.appearance.colors, b.appearance.colors)
    assert a.mesh.vertices.shape != c.mesh.vertices.shape or not np.array_equal(
        a.mesh.vertices, c.mesh.vertices
    )


@pytest.mark.parametrize("family", ["bowl", "mug"])
def test_bowls_and_mugs_are_concave(family):
    for seed in SEEDS:
        obj = make_object(family, seed)
        cavity = np.asarray(obj.params["cavity_point"])[None]
        assert not obj.mesh.contains(cavity)[0]  # the cavity is empty space ...
        assert obj.mesh.convex_hull.contains(cavity)[0]  # ... inside the object's hull
        assert obj.mesh.volume < 0.6 * obj.mesh.convex_hull.volume


def test_mug_handle_is_a_second_part_off_the_axis():
    obj = make_object("mug", 2)
    parts = obj.appearance.face_parts
    assert set(np.unique(parts)) == {0, 1}
    handle_x = obj.mesh.triangles_center[parts == 1][:, 0]
    body_r = obj.params["top_radius"]
    assert handle_x.max() > body_r + 0.01  # sticks out of the body's side


def test_invalid_family_and_seed():
    with pytest.raises(ValueError, match="unknown family"):
        make_object("teapot", 0)
    with pytest.raises(ValueError, match="seed"):
        make_object("can", -1)
    with pytest.raises(ValueError, match="index"):
        object_seed(0, "can", -1)


def test_appearance_patterns_give_varied_valid_colours():
    pts = np.random.default_rng(0).uniform(-0.05, 0.05, size=(2000, 3))
    mesh = trimesh.creation.box((0.1, 0.1, 0.1))
    faces = np.zeros(len(pts), np.int64)
    for pattern in PATTERNS:
        app = Appearance(
            colors=[[0.8, 0.2, 0.1]],
            pattern=pattern,
            pattern_color=(0.1, 0.3, 0.9),
            frequency=60.0,
            label_range=(-0.03, 0.03),
            noise_amplitude=0.0,
        )
        col = app.colors_at(mesh, pts, faces)
        assert col.shape == (2000, 3) and col.min() >= 0 and col.max() <= 1
        if pattern == "plain":
            np.testing.assert_allclose(col, [[0.8, 0.2, 0.1]] * 2000)
        else:
            assert col.std(axis=0).max() > 0.05, pattern
    with pytest.raises(ValueError, match="pattern"):
        Appearance(colors=[[0.5, 0.5, 0.5]], pattern="paisley")
    with pytest.raises(ValueError, match="colors"):
        Appearance(colors=[[1.5, 0.5, 0.5]])
    with pytest.raises(ValueError, match="face_parts"):
        Appearance(colors=[[0.5, 0.5, 0.5]], face_parts=np.array([0, 1]))


def test_vertex_colours_interpolate_barycentrically():
    mesh = trimesh.Trimesh([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]], process=False)
    app = Appearance(colors=[[0, 0, 0]], vertex_colors=np.eye(3), noise_amplitude=0.0)
    col = app.colors_at(mesh, np.array([[0.25, 0.25, 0.0]]), np.array([0]))
    np.testing.assert_allclose(col, [[0.5, 0.25, 0.25]], atol=1e-12)


# --------------------------------------------------------------------------- mesh folders
def _write_folder(folder):
    box = trimesh.creation.box((0.05, 0.08, 0.12))
    box.apply_translation([1.0, 2.0, 3.0])
    box.export(folder / "b_box.stl")
    ball = trimesh.creation.icosphere(2, radius=0.04)
    ball.visual.vertex_colors = np.tile([255, 0, 0, 255], (len(ball.vertices), 1))
    ball.export(folder / "a_ball.ply")
    trimesh.creation.cylinder(0.03, 0.1).export(folder / "c_can.glb")
    (folder / "notes.txt").write_text("not a mesh")


def test_load_mesh_folder(tmp_path):
    _write_folder(tmp_path)
    objs = load_mesh_folder(tmp_path)
    assert [o.instance_id for o in objs] == [
        f"{tmp_path.name}/a_ball.ply",
        f"{tmp_path.name}/b_box.stl",
        f"{tmp_path.name}/c_can.glb",
    ]
    box = objs[1]
    np.testing.assert_allclose(box.mesh.bounds.mean(axis=0), 0.0, atol=1e-9)
    # STL stores float32: offsets and sizes are exact to ~1e-7 m
    np.testing.assert_allclose(box.params["source_offset"], [1.0, 2.0, 3.0], atol=1e-6)
    np.testing.assert_allclose(sorted(box.mesh.extents), [0.05, 0.08, 0.12], atol=1e-6)
    assert box.family == "mesh_folder" and box.params["watertight"]
    ball = objs[0]
    assert ball.params["has_colors"]
    col = ball.appearance.colors_at(ball.mesh, ball.mesh.triangles_center[:5], np.arange(5))
    np.testing.assert_allclose(col, [[1.0, 0.0, 0.0]] * 5)
    again = load_mesh_folder(tmp_path)
    assert again[1].appearance.pattern == box.appearance.pattern  # seeded by file name


def test_load_mesh_folder_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="not found"):
        load_mesh_folder(tmp_path / "missing")
    with pytest.raises(ValueError, match="no mesh files"):
        load_mesh_folder(tmp_path)
    (tmp_path / "readme.md").write_text("x")
    with pytest.raises(ValueError, match="no mesh files"):
        load_mesh_folder(tmp_path)
    with pytest.raises(ValueError, match="not a folder"):
        load_mesh_folder(tmp_path / "readme.md")

    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "broken.glb").write_bytes(b"\x00garbage, not a glTF binary")
    with pytest.raises(ValueError, match=r"broken\.glb"):
        load_mesh_folder(bad)

    mm = tmp_path / "mm"
    mm.mkdir()
    trimesh.creation.box((50.0, 80.0, 120.0)).export(mm / "box_in_mm.stl")
    with pytest.raises(ValueError, match="metres"):
        load_mesh_folder(mm)

    big = tmp_path / "big"
    big.mkdir()
    trimesh.creation.box((0.5, 0.5, 0.5)).export(big / "crate.stl")
    with pytest.warns(UserWarning, match="unusual"):
        assert len(load_mesh_folder(big)) == 1


# --------------------------------------------------------------------------- split
def test_split_is_disjoint_deterministic_and_holds_out_families():
    cfg = SplitConfig(seed=5, instances_per_family=20, test_fraction=0.2)
    split = split_objects(cfg)
    train_ids = {s.instance_id for s in split.train}
    test_ids = {s.instance_id for s in split.test}
    assert not train_ids & test_ids
    assert len(train_ids) == len(split.train) and len(test_ids) == len(split.test)
    assert {s.family for s in split.train}.isdisjoint(cfg.test_families)
    assert {s.family for s in split.test_unseen_families} == set(cfg.test_families)
    n_train_fams = len(FAMILY_NAMES) - len(cfg.test_families)
    assert len(split.test_unseen_instances) == 4 * n_train_fams
    # the rest is train, less the instances smaller test splits would hold (protected)
    assert 0 < len(split.train) <= 16 * n_train_fams
    assert split_objects(cfg) == split
    other = split_objects(SplitConfig(seed=6, instances_per_family=20, test_fraction=0.2))
    assert {s.instance_id for s in other.train} != train_ids
    spec = split.train[0]
    assert spec.build().instance_id == spec.instance_id


def _ids(split: str, objects: int) -> list[str]:
    return [s.instance_id for s in procedural_objects(split, objects, seed=0)]


def test_training_sets_of_any_size_share_no_object_with_the_test_sets():
    # Drawing per family once made a 60-object training set hold 7 of the 24-object test
    # set's 8 unseen instances:
    # the held-out instances depend on how many are drawn per family.
    tests = {k: set(_ids("test", k)) for k in (8, 24, 40, PROTECTED_TEST_OBJECTS)}
    for size in (60, 400, 600, 2400):
        train = set(_ids("train", size))
        assert len(train) == size
        for k, test in tests.items():
            assert not train & test, (size, k)


def test_the_project_test_sets_keep_their_objects():
    # grasp_test (24 objects) and pretrain_test (40), in shard order, as first generated:
    # every figure in docs/ was measured on these objects.
    digest = {k: hashlib.sha256(",".join(_ids("test", k)).encode()).hexdigest()[:16]
              for k in (24, 40)}
    assert digest == {24: "66d1867c2ffd63aa", 40: "acd0ffda1404d8f7"}


def test_split_config_validation():
    with pytest.raises(ValueError, match="unknown families"):
        SplitConfig(families=("can", "teapot"))
    with pytest.raises(ValueError, match="test_families"):
        SplitConfig(families=("can", "box"), test_families=("mug",))
    with pytest.raises(ValueError, match="nothing is left"):
        SplitConfig(families=("mug",), test_families=("mug",))
    with pytest.raises(ValueError, match="test_fraction"):
        SplitConfig(test_fraction=1.0)
    with pytest.raises(ValueError, match="instances_per_family"):
        SplitConfig(instances_per_family=0)
