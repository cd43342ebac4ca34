"""ament_python package backlash_common."""
from glob import glob

from setuptools import find_packages, setup

PACKAGE = 'backlash_common'

setup(
    name=PACKAGE,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + PACKAGE]),
        ('share/' + PACKAGE, ['package.xml']),
        # config is a link to the workspace-level config/ folder, the single
        # source of the parameter files; installed so that `ros2 launch` and
        # the nodes find them in share/.
        ('share/' + PACKAGE + '/config', glob('config/*.yaml')),
        ('share/' + PACKAGE + '/config/vehicles', glob('config/vehicles/*.yaml')),
        ('share/' + PACKAGE + '/config/graphs', glob('config/graphs/*.yaml')),
        ('share/' + PACKAGE + '/config/controllers', glob('config/controllers/*.yaml')),
        ('share/' + PACKAGE + '/config/can', glob('config/can/*.dbc')),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='backlash maintainers',
    maintainer_email='maintainers@backlash-project.org',
    description='What the in-vehicle nodes and the simulator share: vehicle files, design models, '
                'road load and pedal map, node helpers, input checks, the parameter files.',
    license='Apache-2.0',
    entry_points={'console_scripts': []},
)
