from setuptools import find_packages, setup

package_name = 'mt_executor'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    license='Apache-2.0',
    entry_points={'console_scripts': [
        'executor_node = mt_executor.executor_node:main',
        'robot_node = mt_executor.robot_node:main',
    ]},
)
