from setuptools import setup

package_name = 'taksie_learning'

setup(
    name=package_name,
    version='0.1.0',
    packages=[package_name],
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='TaKSIE developers',
    maintainer_email='taksie@example.org',
    description='Checkpoints, episodes, the progress representation and subgoal selection.',
    license='Apache-2.0',
    extras_require={'test': ['pytest']},
    entry_points={
        'console_scripts': [
            'train_representation = taksie_learning.train_representation:main',
            'select_subgoals = taksie_learning.select_subgoals:main',
            'representation_quality = taksie_learning.representation_quality:main',
        ],
    },
)
