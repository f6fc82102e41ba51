"""ament_python package definition for physgen_ros.

`package.xml`, `config/` and `urdf/` are installed into `share/physgen_ros` so that a colcon
install finds them; an editable (development) install reads them from the source tree instead
(see `physgen_ros/resources.py`).
"""

from glob import glob

from setuptools import find_packages, setup

PACKAGE = "physgen_ros"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(include=[PACKAGE, f"{PACKAGE}.*", "msg_adapters", "msg_adapters.*"]),
    # the shipped Stage A model and the bundled sample bags travel with the code
    package_data={PACKAGE: ["weights/*/*.json", "weights/*/*/*", "sample_bags/*/*"]},
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/config", glob("config/*")),
        (f"share/{PACKAGE}/urdf", glob("urdf/*")),
    ],
    install_requires=["setuptools"],
    zip_safe=False,
    maintainer="physgen_ros developers",
    maintainer_email="physgen@example.com",
    description="Physically grounded reconstruction of hand-held objects (ROS 2).",
    license="Apache-2.0",
    python_requires=">=3.10",
    entry_points={
        "console_scripts": [
            "physgen = physgen_ros.cli:main",
            "reconstruction_node = physgen_ros.nodes.reconstruction_main:main",
            "xela_can_bridge = physgen_ros.nodes.xela_can_bridge:main",
        ],
    },
)
