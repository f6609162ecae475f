from glob import glob

from setuptools import find_packages, setup

PACKAGE = "wavedriver_sim"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + PACKAGE]),
        ("share/" + PACKAGE, ["package.xml"]),
        ("share/" + PACKAGE + "/scenarios", sorted(glob("scenarios/*.yaml"))),
        ("share/" + PACKAGE + "/config", sorted(glob("config/*"))),
    ],
    package_data={PACKAGE: ["py.typed"]},
    # pip-only dependencies (the rest are rosdep keys in package.xml)
    install_requires=["setuptools", "rosbags", "mcap", "zstandard", "foxglove-sdk", "dask", "distributed"],
    # aot: `wavedriver export --aot` (the Adaptive Optics Telemetry standard); astropy comes with it
    extras_require={"aot": ["aotpy"]},  # pinned in constraints.txt (3.2.1), installed by `make aot`
    zip_safe=True,
    maintainer="WaveDriver developers",
    maintainer_email="wavedriver-dev@example.org",
    description=(
        "WaveDriver environment physics (disturbances, photometry, LGS spacecraft, PSDs), "
        "telescope/spacecraft/recorder nodes, launcher and CLI."
    ),
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "telescope = wavedriver_sim.graph.nodes.telescope:main",
            "lgs_spacecraft = wavedriver_sim.graph.nodes.lgs_spacecraft:main",
            "recorder = wavedriver_sim.bag.recorder:main",
            "foxglove_bridge = wavedriver_sim.graph.nodes.foxglove_bridge:main",
            "wavedriver = wavedriver_sim.cli.main:main",
        ],
        "wavedriver.subcommands": [  # the wavedriver CLI's subcommands (wavedriver_sim.cli)
            "launch = wavedriver_sim.cli.launch",
            "analyze = wavedriver_sim.cli.analyze",
            "sweep = wavedriver_sim.cli.sweep",
            "play = wavedriver_sim.cli.play",
            "reproduce = wavedriver_sim.cli.reproduce",
            "export = wavedriver_sim.cli.export",
        ],
    },
)
