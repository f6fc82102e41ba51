"""``colcon build --packages-select physgen_ros`` in a scratch workspace, and the install used
without sourcing anything.

No ROS installation on disk is needed: colcon-ros builds an ``ament_python`` package with
setuptools (``setup.py`` + ``setup.cfg``'s ``lib/physgen_ros`` script dir) and needs neither
ament_package nor a sourced underlay. The workspace's ``src/physgen_ros`` is a symlink to this
source tree; build, install and log folders live in the scratch workspace, so the source tree
is not written to. The install is then used the way ``setup.bash`` would set it up, by hand:
``PYTHONPATH`` (the installed modules, ahead of the editable install of this checkout),
``AMENT_PREFIX_PATH`` (``share/physgen_ros``), ``PATH`` (the console scripts).
"""

import os
import subprocess
import sys
import sysconfig
from pathlib import Path

PACKAGE = "physgen_ros"
SOURCE = Path(__file__).resolve().parent.parent
SCRIPTS = ("physgen", "reconstruction_node", "xela_can_bridge")


def _run(cmd, cwd, env, timeout=240):
    done = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
    assert done.returncode == 0, f"{cmd} failed:\n{done.stdout[-3000:]}\n{done.stderr[-3000:]}"
    return done.stdout


def _outputs_in_source():
    names = ("build", "install", "log", f"{PACKAGE}.egg-info")
    return {n for n in names if (SOURCE / n).exists()}


def test_colcon_build_installs_a_runnable_package(tmp_path):
    colcon = Path(sys.executable).parent / "colcon"
    assert colcon.is_file(), "colcon is not installed: make install (requirements.txt)"
    (tmp_path / "src").mkdir()
    (tmp_path / "src" / PACKAGE).symlink_to(SOURCE, target_is_directory=True)
    env = {
        **os.environ,
        "COLCON_HOME": str(tmp_path / "colcon_home"),  # no user mixins or defaults
        "OMP_NUM_THREADS": "1",
    }
    env.pop("AMENT_PREFIX_PATH", None)
    env.pop("COLCON_PREFIX_PATH", None)
    before = _outputs_in_source()
    _run([str(colcon), "build", "--packages-select", PACKAGE], tmp_path, env)

    prefix = tmp_path / "install" / PACKAGE
    site = prefix / Path(sysconfig.get_path("purelib")).relative_to(sys.prefix)
    lib = prefix / "lib" / PACKAGE  # where `ros2 run physgen_ros <script>` looks
    for script in SCRIPTS:
        assert os.access(lib / script, os.X_OK), f"{script} not installed in {lib}"
    share = prefix / "share" / PACKAGE
    assert (share / "package.xml").is_file()
    assert (prefix / "share/ament_index/resource_index/packages" / PACKAGE).is_file()
    assert (share / "config" / "reconstruction_node.yaml").is_file()
    assert list((share / "urdf").glob("*.yaml")), "hand descriptions not installed"

    run_env = {
        **env,
        "PYTHONPATH": str(site),
        "AMENT_PREFIX_PATH": str(prefix),
        "PATH": f"{lib}{os.pathsep}{env.get('PATH', '')}",
    }
    out = _run(["physgen", "--help"], tmp_path, run_env, timeout=120)
    assert "replay" in out and "demo" in out
    # the console script imported the installed copy, which finds its installed share folder
    probe = (
        "import physgen_ros, physgen_ros.nodes.reconstruction_node, physgen_ros.resources as r;"
        "print(physgen_ros.__file__); print(r.share_dir())"
    )
    where, share_dir = _run([sys.executable, "-c", probe], tmp_path, run_env).split()
    assert Path(where).is_relative_to(site), where
    assert Path(share_dir) == share
    assert _outputs_in_source() == before, "colcon wrote into the source tree"
