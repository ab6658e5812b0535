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
    install_requires=['setuptools'],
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
