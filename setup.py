"""ament_python packaging of flash_ros: the ament index marker, config, maps and weights."""

import os
from glob import glob

from setuptools import find_packages, setup

PACKAGE = 'flash_ros'


def _tree(top):
    """data_files entries that install every file under `top` (bag folders) into share/."""
    dirs = {}
    for path in glob(top + '/**/*', recursive=True):
        if os.path.isfile(path):
            dirs.setdefault(os.path.dirname(path), []).append(path)
    return [(os.path.join('share', PACKAGE, d), sorted(f)) for d, f in sorted(dirs.items())]

setup(
    name=PACKAGE,
    version='0.1.0',
    packages=find_packages(exclude=['test', 'benchmarks']),
    package_data={PACKAGE: ['models/*']},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + PACKAGE]),
        ('share/' + PACKAGE, ['package.xml']),
        ('share/' + PACKAGE + '/config', glob('config/*.yaml')),
        ('share/' + PACKAGE + '/launch', glob('launch/*.launch.xml')),
        # wrappers in bin/ (on PATH once install/setup.bash is sourced) for the executables in lib/flash_ros
        ('bin', sorted(glob('scripts/*'))),
        ('share/' + PACKAGE + '/config/maps', sorted(glob('config/maps/*.xodr') + glob('config/maps/*.osm'))),
        ('share/' + PACKAGE + '/models', glob('flash_ros/models/*')),
    ] + _tree('bags'),
    # Python and lower bounds as on ROS 2 Jazzy's Ubuntu 24.04 (Python 3.12, apt's numpy 1.26.4, matplotlib 3.6.3,
    # PyYAML 6.0.1, tqdm 4.66.2; `make test-noble`) up to the pins of requirements.txt (Python 3.11, numpy 2).
    # rosdep installs the python3-* keys of package.xml; the pip-only packages: README "In a ROS 2 Jazzy workspace".
    python_requires='>=3.11, <3.13',
    install_requires=[
        'setuptools',
        'numpy>=1.26',
        'pyyaml>=6.0.1',
        'tqdm>=4.66',
        'matplotlib>=3.6',
        'rosbags>=0.11.9',
        'mcap>=1.6.0',
        'mcap-ros2-support>=0.6.0',
        'pyxodr>=0.1.3',
        'numba>=0.68',
    ],
    zip_safe=True,
    maintainer='flash_ros maintainers',
    maintainer_email='maintainers@flash-ros.dev',
    description='Flash motion prediction for ROS 2 Jazzy',
    license='Apache-2.0',
    extras_require={'test': ['pytest', 'hypothesis']},
    entry_points={
        'console_scripts': [
            'predictor = flash_ros.ros.node:main',
            'ngsim_to_bag = flash_ros.cli.ngsim_to_bag:main',
            'replay = flash_ros.cli.replay:main',
            'evaluate = flash_ros.cli.evaluate:main',
            'calibrate = flash_ros.cli.calibrate:main',
            'train = flash_ros.cli.train:main',
            'eval_profiles = flash_ros.cli.eval_profiles:main',
            'build_maps = flash_ros.cli.build_maps:main',
            'draw_map = flash_ros.cli.draw_map:main',
        ],
    },
)
