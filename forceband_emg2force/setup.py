from glob import glob

from setuptools import find_packages, setup

PACKAGE = "forceband_emg2force"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    package_data={"": ["*.msg", "*.yaml"]},
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/config", glob("config/*.yaml")),
    ],
    install_requires=["setuptools"],
    zip_safe=False,
    maintainer="ForceBand maintainers",
    maintainer_email="maintainers@forceband.dev",
    description="EMG2Force: per-finger force from wrist sEMG and IMU; training, calibration, evaluation, live estimation, bag labeling.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "emg2force_node = forceband_emg2force.nodes.emg2force_node:main",
        ],
        "forceband.commands": [
            "emg2force = forceband_emg2force.commands:register",
        ],
    },
)
