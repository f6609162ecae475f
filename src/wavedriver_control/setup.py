from setuptools import find_packages, setup

PACKAGE = "wavedriver_control"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + PACKAGE]),
        ("share/" + PACKAGE, ["package.xml"]),
    ],
    package_data={PACKAGE: ["py.typed"]},
    # pip-only dependencies (the rest are rosdep keys in package.xml); torch for the NN controller,
    # rule4ml for the FPGA predictions (controllers/rule4ml_estimate.py; tools/install_fpga.sh)
    install_requires=["setuptools", "control"],
    extras_require={"nn": ["torch"], "fpga": ["rule4ml==0.2.0"]},
    zip_safe=True,
    maintainer="WaveDriver developers",
    maintainer_email="wavedriver-dev@example.org",
    description=(
        "WaveDriver control: 1D error budget, requirement limits, GUI, controllers (integrator, LQG, NN), loop nodes."
    ),
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "m1_metrology_loop = wavedriver_control.nodes.m1_metrology_loop:main",
            "hbdm_loop = wavedriver_control.nodes.hbdm_loop:main",
        ],
        "wavedriver.subcommands": [  # the wavedriver CLI's subcommands (wavedriver_sim.cli)
            "budget = wavedriver_control.cli.budget",
            "requirements = wavedriver_control.cli.requirements",
            "gui = wavedriver_control.cli.gui",
            "controllers = wavedriver_control.cli.controllers",
        ],
        "wavedriver.reproduce": [  # studies of `wavedriver reproduce` (wavedriver_sim.batch.reproduce)
            "control = wavedriver_control.studies.reproduce_rows:studies",
        ],
        "wavedriver.loop_models": [  # modelled loop rejection beside the measured ETF (wavedriver_sim.bag.etf)
            "integrator = wavedriver_control.model.etf:integrator_etf",
        ],
    },
)
