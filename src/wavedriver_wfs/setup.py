from setuptools import find_packages, setup

PACKAGE = "wavedriver_wfs"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + PACKAGE]),
        ("share/" + PACKAGE, ["package.xml"]),
    ],
    package_data={PACKAGE: ["py.typed"]},
    # pip-only dependencies (the rest are rosdep keys in package.xml)
    install_requires=["setuptools", "hcipy"],
    zip_safe=True,
    maintainer="WaveDriver developers",
    maintainer_email="wavedriver-dev@example.org",
    description=(
        "WaveDriver wavefront sensors on hcipy (ZWFS, pupil-chopping, Mach-Zehnder, photonic lantern), "
        "reconstructors, noise studies, WFS nodes."
    ),
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "lgs_wfs = wavedriver_wfs.nodes.lgs_wfs:main",
            "pl_wfs = wavedriver_wfs.nodes.pl_wfs:main",
        ],
        "wavedriver.subcommands": [  # the wavedriver CLI's subcommands (wavedriver_sim.cli)
            "wfs-noise = wavedriver_wfs.cli.noise",
            "trade = wavedriver_wfs.cli.trade",
        ],
        "wavedriver.reproduce": [  # studies of `wavedriver reproduce` (wavedriver_sim.batch.reproduce)
            "wfs = wavedriver_wfs.studies.reproduce_rows:studies",
        ],
        "wavedriver.pupils": [  # pupils and modal bases as arrays (wavedriver_sim.bag.export: the AOT file's modes)
            "pupils = wavedriver_wfs.sensors.pupils:pupil_and_bases",
        ],
    },
)
