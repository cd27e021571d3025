from glob import glob

from setuptools import find_packages, setup

package_name = "vi_planner"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(include=["vi_planner", "vi_planner.*"]),
    # The compiled Newton loop's C sources, compiled at run time (vi_planner/core/kernel.py).
    package_data={"vi_planner.core": ["csrc/*.c", "csrc/*.h"]},
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        ("share/" + package_name + "/config", glob("config/*.yaml")),
        ("share/" + package_name + "/launch", glob("launch/*.launch.py")),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="vi_planner developers",
    maintainer_email="vi-planner@example.com",
    description="Optimal trajectory planning for nonholonomic systems with discrete variational integrators.",
    license="Apache-2.0",
    tests_require=["pytest"],
    entry_points={
        "console_scripts": [
            "vi-planner = vi_planner.tools.cli:main",
            "vi_planner_node = vi_planner.ros.node:main",
        ],
    },
)
