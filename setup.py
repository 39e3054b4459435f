"""ament_python package definition for humanoid_estimator."""

from glob import glob

from setuptools import find_packages, setup

PACKAGE = 'humanoid_estimator'

# Versions known to work together (CPython 3.11/3.12, Jazzy wheels from PyPI).
CORE = [
    'numpy==2.4.6',
    'scipy==1.17.1',
    'numba==0.68.1',
    'pin==4.1.0',
    'example-robot-data==6.0.0',
    'PyYAML==6.0.4',
    'rosbags==0.11.9',
    'mcap==1.6.0',
    'mcap-ros2-support==0.6.0',
]
EXTRAS = {
    'ros': ['ros-jazzy-rclpy[fastrtps]==7.1.6', 'ros-jazzy-common-interfaces==5.3.6'],
    'sim': ['mujoco==4.0.1'],
    'plot': ['matplotlib==3.11.2'],
    'test': [
        'pytest==9.2.0',
        'hypothesis==6.173.2',
        'colcon-common-extensions==0.3.0',
        'ruff==0.17.7',
    ],
}
EXTRAS['all'] = sorted({req for reqs in EXTRAS.values() for req in reqs})

setup(
    name=PACKAGE,
    version='0.1.0',
    packages=find_packages(exclude=['test', 'test.*']),
    package_data={PACKAGE: ['py.typed']},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + PACKAGE]),
        ('share/' + PACKAGE, ['package.xml']),
        ('share/' + PACKAGE + '/config', glob('config/*.yaml')),
    ],
    python_requires='>=3.11',
    install_requires=CORE,
    extras_require=EXTRAS,
    zip_safe=False,   # numba caches compiled kernels beside the sources
    maintainer='humanoid_estimator maintainers',
    maintainer_email='maintainers@humanoid-estimator.dev',
    description='Floating-base state estimation for humanoid robots (EKFs on Pinocchio, ROS 2).',
    license='BSD-3-Clause',
    entry_points={
        'console_scripts': [
            'humanoid-estimator = humanoid_estimator.cli:main',
            'humanoid-estimator-sim = humanoid_estimator.sim.cli:main',
            'estimator_node = humanoid_estimator.ros.node:main',
        ],
    },
)
