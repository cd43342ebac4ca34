"""ament_python package backlash_estimator."""
from glob import glob

from setuptools import find_packages, setup

PACKAGE = 'backlash_estimator'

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
    description=('Event-based pulse prefilters, switched Kalman filter for the backlash size and '
                 'switched EKF for the powertrain state and the position in the backlash gap'),
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'pulse_prefilter = backlash_estimator.nodes.pulse_prefilter:main',
            'size_estimator = backlash_estimator.nodes.size_estimator:main',
            'state_estimator = backlash_estimator.nodes.state_estimator:main',
            'can_bridge = backlash_estimator.nodes.can_bridge:main',
            'bag_recorder = backlash_estimator.nodes.bag_recorder:main',
            'bag_player = backlash_estimator.nodes.bag_player:main',
            'replay = backlash_estimator.replay:main',
            'can_log = backlash_estimator.can_log:cli',
            'report = backlash_estimator.report:cli',
        ],
    },
)
