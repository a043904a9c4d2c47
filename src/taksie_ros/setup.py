from setuptools import setup

package_name = 'taksie_ros'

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
    description='The ROS 2 layer of the TaKSIE nodes: QoS profiles from the contract, message builders, the node main loop.',
    license='Apache-2.0',
    extras_require={'test': ['pytest']},
)
