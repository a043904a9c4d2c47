from glob import glob

from setuptools import setup

package_name = 'taksie_sim_bridge'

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
    description='PyBullet stand-in for the FR3 driver on a CALVIN-like desk.',
    license='Apache-2.0',
    extras_require={'test': ['pytest']},
    entry_points={
        'console_scripts': [
            'node = taksie_sim_bridge.node:main',
            'open_drawer = taksie_sim_bridge.open_drawer:main',
            'bench = taksie_sim_bridge.bench:main',
            'contact = taksie_sim_bridge.contact:main',
        ],
    },
)
