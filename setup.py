import os
from glob import glob

from setuptools import find_packages, setup

package_name = 'hev_cruise_planner'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test', 'test.*']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        (os.path.join('share', package_name, 'config'), glob('config/*.yaml')),
        (os.path.join('share', package_name, 'launch'), glob('launch/*.launch.py')),
    ],
    install_requires=['setuptools'],
    extras_require={
        'dask': ['dask[distributed]>=2026.8.0'],     # the study on a Dask cluster (hev_cruise_planner.study)
        'traffic': ['fastsim>=3.1.0', 'eclipse-sumo>=1.28.0', 'libsumo>=1.28.0', 'sumolib>=1.28.0',
                    'traci>=1.28.0'],                 # drive cycles and the SUMO co-simulation (traffic)
    },
    zip_safe=True,
    maintainer='hev_cruise_planner developers',
    maintainer_email='team@hev-cruise-planner.invalid',
    description='Fuel-optimal pulse-and-glide cruise planner for parallel HEVs (LGL knotting, CasADi), '
                'with a ROS 2 node.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'planner = hev_cruise_planner.ros.entry:planner',
            'planner_lifecycle = hev_cruise_planner.ros.entry:planner_lifecycle',
            'plan_client = hev_cruise_planner.ros.client:main',
            'hev_cruise_plan = hev_cruise_planner.cli:main',
            'vehicle_sim = hev_cruise_planner.ros.entry:vehicle_sim',
        ],
    },
)
