"""Build script for the ahpf_nav_ros ament_python package."""

from glob import glob

from setuptools import find_packages, setup

PACKAGE = 'ahpf_nav_ros'

setup(
    name=PACKAGE,
    version='0.1.0',
    packages=find_packages(exclude=['test', 'benchmarks']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + PACKAGE]),
        ('share/' + PACKAGE, ['package.xml']),
        ('share/' + PACKAGE + '/config', glob('config/*.yaml') + glob('config/*.pgm')
         + glob('config/*.png') + glob('config/*.xml')),
        ('share/' + PACKAGE + '/params', glob('params/*.yaml')),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='ahpf_nav_ros developers',
    maintainer_email='dev@ahpf-nav.invalid',
    description='Reinforcement-learned harmonic potential field navigation for ROS 2.',
    license='Apache-2.0',
    tests_require=['pytest'],
    entry_points={
        'console_scripts': [
            'planner_node = ahpf_nav_ros.ros.planner_node:main',
            'mission_node = ahpf_nav_ros.ros.mission_node:main',
            'sim_node = ahpf_nav_ros.ros.sim_node:main',
            'train_policies = ahpf_nav_ros.cli.train:main',
            'evaluate_policies = ahpf_nav_ros.cli.evaluate:main',
        ],
    },
)
