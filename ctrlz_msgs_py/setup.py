from setuptools import setup

package_name = 'ctrlz_msgs_py'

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
    maintainer='ctrlz developers',
    maintainer_email='dev@ctrlz.invalid',
    description='The ctrlz wire contract over standard ROS 2 interfaces.',
    license='Apache-2.0',
)
