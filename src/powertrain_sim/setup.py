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
            'can_plant = powertrain_sim.can_plant:cli',
            'fleet = powertrain_sim.fleet:cli',
        ],
    },
)
