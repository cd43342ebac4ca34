"""ament_python package powertrain_sim."""
from glob import glob

from setuptools import find_packages, setup

PACKAGE = 'powertrain_sim'

setup(
    name=PACKAGE,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + PACKAGE]),
        ('share/' + PACKAGE, ['package.xml']),
        ('share/' + PACKAGE + '/launch', glob('launch/*.launch.py')),
        # config is a link to the workspace-level config/ folder, the single
        # source of the parameter files; installed so that `ros2 launch`
        # finds them in share/.
        ('share/' + PACKAGE + '/config', glob('config/*.yaml')),
        ('share/' + PACKAGE + '/config/vehicles', glob('config/vehicles/*.yaml')),
        ('share/' + PACKAGE + '/config/graphs', glob('config/graphs/*.yaml')),
        ('share/' + PACKAGE + '/config/controllers', glob('config/controllers/*.yaml')),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='backlash maintainers',
    maintainer_email='maintainers@backlash-project.org',
    description='Simulated automotive powertrain with backlash and tooth-wheel sensors.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'plant = powertrain_sim.nodes.plant:main',
            'scenario = powertrain_sim.nodes.scenario:main',
        ],
    },
)
