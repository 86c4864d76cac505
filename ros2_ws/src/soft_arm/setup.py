"""ament_python package of the node graph (segment node, beam simulator)."""

from pathlib import Path

from setuptools import find_packages, setup

PACKAGE = "soft_arm"
here = Path(__file__).resolve().parent


def config_files():
    """(install dir, [files]) for every file under config/, keeping the sub-directories."""
    out = {}
    for f in sorted((here / "config").rglob("*")):
        if f.is_file():
            rel = f.relative_to(here)
            out.setdefault(str(Path("share", PACKAGE, rel.parent)), []).append(str(rel))
    return list(out.items())


setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
    ] + config_files(),
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="softarm maintainers",
    maintainer_email="maintainers@softarm.invalid",
    description="Decentralized control of a segmented soft robot arm: segment nodes and a beam simulator",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "segment_node = soft_arm.segment_node:main",
            "beam_simulator = soft_arm.beam_simulator:main",
            "foxglove_bridge = soft_arm.foxglove_bridge:main",
        ],
    },
)
