"""ament_python package backlash_controller."""
from glob import glob

from setuptools import find_packages, setup

PACKAGE = 'backlash_controller'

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
    description='Driver-pedal arbiter and backlash controllers',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'arbiter = backlash_controller.nodes.arbiter:main',
        ],
    },
)
