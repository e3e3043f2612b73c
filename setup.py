"""ament_python package definition (setup.cfg and pyproject.toml: where the scripts go)."""
import os
from glob import glob

from setuptools import find_packages, setup

package_name = 'formation_ros'


def files(pattern: str) -> list[str]:
    return sorted(f for f in glob(pattern) if os.path.isfile(f))


setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test', 'test.*']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config', files('config/*')),
        ('share/' + package_name + '/launch', files('launch/*.launch.py')),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='formation_ros maintainers',
    maintainer_email='maintainers@users.noreply.formationros.example',
    description='Leader-follower formation control of Khepera robots from mocap positions',
    license='Apache-2.0',
    python_requires='>=3.10',
    entry_points={
        'console_scripts': [
            'trajectory = formation_ros.nodes.trajectory:main',
            'leader = formation_ros.nodes.robot.node:leader_main',
            'follower = formation_ros.nodes.robot.node:follower_main',
            'robot_host = formation_ros.nodes.robot_host:main',
            'khepera_sim = formation_ros.nodes.khepera_sim:main',
            'sim_clock = formation_ros.nodes.sim_clock:main',
            'convoy = formation_ros.convoy.cli:main',
            'record = formation_ros.bag.record:main',
            'replay = formation_ros.bag.replay:main',
            'report = formation_ros.bag.report:main',
            'formation_sim = formation_ros.sim.cli:main',
            'estop = formation_ros.convoy.estop:main',
        ],
    },
)
