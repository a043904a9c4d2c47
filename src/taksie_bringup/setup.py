from glob import glob

from setuptools import setup

package_name = 'taksie_bringup'

setup(
    name=package_name,
    version='0.1.0',
    packages=[package_name],
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config', glob('config/*.yaml')),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='TaKSIE developers',
    maintainer_email='taksie@example.org',
    description='The TaKSIE graph in one command and its closed-loop evaluation.',
    license='Apache-2.0',
    extras_require={'test': ['pytest']},
    entry_points={
        'console_scripts': [
            'graph = taksie_bringup.runner:main',
            'evaluate = taksie_bringup.evaluate:main',
            'say = taksie_bringup.say:main',
            'sim_check = taksie_bringup.sim_check:main',
            'label_ceiling = taksie_bringup.label_ceiling:main',
            'oracle = taksie_bringup.oracle:main',
        ],
    },
)
