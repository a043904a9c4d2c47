from glob import glob

from setuptools import setup

package_name = 'taksie_demos'

setup(
    name=package_name,
    version='0.1.0',
    packages=[package_name, package_name + '.skills'],
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config', glob('config/*.yaml')),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='TaKSIE developers',
    maintainer_email='taksie@example.org',
    description='Teleoperation, episode recording, scripted demonstrations and bag replay.',
    license='Apache-2.0',
    extras_require={'test': ['pytest']},
    entry_points={
        'console_scripts': [
            'teleop = taksie_demos.teleop:main',
            'recorder = taksie_demos.recorder:main',
            'operator = taksie_demos.operator_node:main',
            'generate = taksie_demos.generate:main',
            'replay = taksie_demos.replay:main',
            'reindex = taksie_demos.reindex:main',
            'bench = taksie_demos.bench:main',
        ],
    },
)
