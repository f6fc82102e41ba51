"""The sensor file: committed iCub layout, its generator, loader validation."""

import copy

import numpy as np
import pytest
import trimesh
import yaml

from physgen_ros.geometry.urdf_mesh import load_urdf
from physgen_ros.resources import icub_model_file, urdf_dir
from physgen_ros.touch.sensor_file import (
    DEFAULT_SENSOR_FILE,
    hand_sensors_from_dict,
    hand_sensors_to_dict,
    load_sensor_file,
)
from physgen_ros.touch.sensor_layout import (
    PadSpec,
    generate_hand_sensors,
    icub_mk3_left_pads,
    link_mesh,
    project_taxel_grid,
)


@pytest.fixture(scope="module")
def urdf():
    return load_urdf(icub_model_file("left_hand_mk3"))


@pytest.fixture(scope="module")
def raw_dict():
    return yaml.safe_load((urdf_dir() / DEFAULT_SENSOR_FILE).read_text())


def test_committed_file_covers_every_fingertip_link(urdf):
    hand = load_sensor_file()
    tips = sorted(link for link in urdf.link_map if "fingertip" in link)
    assert sorted(s.link for s in hand.sensors) == tips and len(tips) == 4
    assert hand.root_link == urdf.base_link == "l_hand_palm_link"
    assert hand.num_taxels == 64 and hand.bitrate == 1_000_000
    for sensor in hand.sensors:
        assert sensor.taxel_ids.tolist() == list(range(16))
        mesh = link_mesh(urdf, sensor.link)
        _, dist, _ = trimesh.proximity.closest_point(mesh, sensor.positions)
        assert dist.max() < 1e-5  # taxels lie on the link surface
        assert (sensor.normals[:, 2] > 0.5).all()  # on the palmar (+z) side, outward


def test_committed_file_is_what_the_generator_makes(urdf):
    hand = generate_hand_sensors(urdf, icub_mk3_left_pads(), hand="icub_left_hand_mk3")
    committed = load_sensor_file()
    for new, old in zip(hand.sensors, committed.sensors, strict=True):
        np.testing.assert_allclose(new.positions, old.positions, atol=1e-6)
        np.testing.assert_allclose(new.normals, old.normals, atol=1e-5)
    assert hand.boards == committed.boards


def test_grid_that_runs_off_the_pad_is_refused(urdf):
    mesh = link_mesh(urdf, "l_hand_index_fingertip_link")
    with pytest.raises(ValueError, match=r"off the pad|miss"):
        project_taxel_grid(mesh, PadSpec("l_hand_index_fingertip_link", 2, pitch_across=0.006))
    with pytest.raises(ValueError, match="perpendicular"):
        project_taxel_grid(mesh, PadSpec("x", 2, along=(1, 0, 1)))


def test_round_trip_and_geometry_lookup(raw_dict):
    hand = hand_sensors_from_dict(raw_dict)
    again = hand_sensors_from_dict(hand_sensors_to_dict(hand))
    assert again.boards == hand.boards
    pos, nrm = hand.geometry([2, 2], [0, 15])
    np.testing.assert_allclose(nrm, hand.sensor(2).normals[[0, 15]], atol=1e-6)
    np.testing.assert_allclose(pos, hand.sensor(2).positions[[0, 15]], atol=1e-6)
    with pytest.raises(ValueError, match="unknown taxel"):
        hand.geometry([2], [16])


def _broken(raw_dict, edit):
    d = copy.deepcopy(raw_dict)
    edit(d)
    return d


@pytest.mark.parametrize(("edit", "match"), [
    (lambda d: d.update(extra=1), "unknown keys"),
    (lambda d: d["sensors"][0].update(colour="red"), "unknown keys"),
    (lambda d: d["can"]["boards"][0].update(speed=1), "unknown keys"),
    (lambda d: d["sensors"][1].update(sensor_id=1), "duplicate sensor ids"),
    (lambda d: d["sensors"][0]["normals"].__setitem__(0, [0, 0, 2]), "unit"),
    (lambda d: d["sensors"][0]["positions"].pop(), "shape"),
    (lambda d: d["can"]["boards"][1].update(reply_ids=d["can"]["boards"][0]["reply_ids"]),
     "used twice"),
    (lambda d: d["can"]["boards"].pop(), "one board per sensor"),
    (lambda d: d["can"]["boards"][0].update(start_id=0x800), "11-bit"),
    (lambda d: d["can"]["boards"][0].update(reply_base_id=0x710), "exactly one"),
])
def test_invalid_files_are_rejected(raw_dict, edit, match):
    with pytest.raises(ValueError, match=match):
        hand_sensors_from_dict(_broken(raw_dict, edit))


def test_reply_base_id_expands_to_consecutive_ids(raw_dict):
    def edit(d):
        board = d["can"]["boards"][3]
        del board["reply_ids"]
        board["reply_base_id"] = 0x600

    hand = hand_sensors_from_dict(_broken(raw_dict, edit))
    assert hand.boards[3].reply_ids == tuple(range(0x600, 0x610))
