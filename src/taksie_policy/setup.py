from glob import glob

from setuptools import setup

package_name = 'taksie_policy'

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
    description="TaKSIE's goal-conditioned diffusion policy and its node.",
    license='Apache-2.0',
    extras_require={'test': ['pytest']},
    entry_points={
        'console_scripts': [
            'node = taksie_policy.node:main',
            'train = taksie_policy.train:main',
            'bench = taksie_policy.bench:main',
            'compress = taksie_policy.compress:main',
        ],
    },
)
