"""The ``physgen`` front door: demo outputs, bench JSON, clear errors."""

import json
import subprocess
import sys

import numpy as np
import trimesh

from physgen_ros.cli import main
from physgen_ros.data.engine_demo import run_engine_demo


def test_demo_writes_the_sample_and_its_bag(tmp_path):
    summary = run_engine_demo(tmp_path)
    for name in (
        "object_posed.ply",
        "hand_posed.ply",
        "object_sdf_surface.ply",
        "hand_sdf_surface.ply",
        "contacts.ply",
        "render.png",
        "conditioning.png",
        "sample_sheet.png",
    ):
        assert (tmp_path / name).stat().st_size > 0
    assert json.loads((tmp_path / "summary.json").read_text()) == summary
    assert 0.0 <= summary["occlusion_ratio"] <= 0.7
    # the SDF surface comes back watertight, in metres in the camera frame, on the object
    surface = trimesh.load(tmp_path / "object_sdf_surface.ply")
    posed = trimesh.load(tmp_path / "object_posed.ply")
    assert surface.is_watertight
    assert np.linalg.norm(surface.centroid - posed.centroid) < 0.01
    assert 0.1 < surface.centroid[2] < 1.0
    assert (tmp_path / "sample_bag" / "metadata.yaml").is_file()


def test_bench_sdf_prints_one_json_line():
    out = subprocess.run(
        [sys.executable, "-m", "physgen_ros.cli", "bench", "sdf", "--repeats", "1"],
        capture_output=True,
        text=True,
        check=True,
    ).stdout.strip()
    assert len(out.splitlines()) == 1
    result = json.loads(out)
    assert result["ms_median"] > 0 and result["cpu_count"] >= 1 and result["faces"] > 30000


def test_errors_are_reported_not_raised(capsys):
    assert main(["bench", "sdf", "--repeats", "0"]) == 2
    assert "repeats must be" in capsys.readouterr().err
