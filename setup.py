"""ament_python package `grasp_cell`: colcon build puts the executables in lib/grasp_cell."""

from glob import glob

from setuptools import find_packages, setup

PACKAGE = "grasp_cell"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(include=["cell_contract*", "grasp_sim_node*", "heightmap_node*", "policy_node*", "scripted_policy_node*",
                                    "cell_executor*", "grasp_cell*"]),
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/launch", glob("launch/*.py")),
        (f"share/{PACKAGE}/config", glob("config/*.yaml") + glob("config/*.xml")),
    ],
    install_requires=["setuptools"],
    # `grasp_cell view` (Rerun, ~540 MB) and its browser test (Playwright drives the system's chromium): optional
    extras_require={"view": ["rerun-sdk==0.47.0"], "view-test": ["playwright==1.66.1"]},
    zip_safe=True,
    maintainer="grasp_cell developers",
    maintainer_email="dev@grasp-cell.invalid",
    description="Simulated grasping cell with online DQN push/grasp learning over ROS 2.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "grasp_sim_node = grasp_sim_node.node:main",
            "heightmap_node = heightmap_node.node:main",
            "policy_node = policy_node.node:main",
            "scripted_policy_node = scripted_policy_node.node:main",
            "cell_executor = cell_executor.node:main",
            "grasp_cell = grasp_cell.cli:main",
        ],
    },
)
