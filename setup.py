"""Install fflogo_core (ROS-free registration library) and fflogo_ros (the rclpy node) as one ament_python package."""
from glob import glob

from setuptools import find_packages, setup

PACKAGE = "fflogo_ros"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(include=["fflogo_core", "fflogo_core.*", "fflogo_ros", "fflogo_ros.*"]),
    package_data={"fflogo_core": ["weights/*.pt"], "fflogo_ros": ["*.xml"]},
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/config", glob("config/*.yaml")),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="fflogo developers",
    maintainer_email="dev@fflogo.invalid",
    description="FF-LOGO cross-modality (stereo-to-LiDAR-map) registration and ROS 2 localization.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "localizer = fflogo_ros.node:main",
            "localizer_lifecycle = fflogo_ros.lifecycle:main",
            "fflogo = fflogo_core.cli:main",
        ],
    },
)
