from setuptools import setup

package_name = 'ctrlz_msgs_py'

setup(
    name=package_name,
    version='0.1.0',
    packages=[package_name],
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config', ['config/fastdds_shm.xml']),
    ],
    install_requires=['setuptools'],
    # colcon test then runs pytest here, which finds nothing: the suite runs under ctrlz_ros
    # (its pytest.ini). Without it colcon's unittest discovery would import testing.py.
    extras_require={'test': ['pytest']},
    zip_safe=True,
    maintainer='ctrlz developers',
    maintainer_email='dev@ctrlz.invalid',
    description='The ctrlz wire contract over standard ROS 2 interfaces.',
    license='Apache-2.0',
)
