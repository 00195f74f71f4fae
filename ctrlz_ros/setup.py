from setuptools import setup

package_name = 'ctrlz_ros'

setup(
    name=package_name,
    version='0.1.0',
    packages=[package_name, package_name + '.core', package_name + '.cli'],
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/launch', ['launch/supervisor.launch.py']),
        ('share/' + package_name + '/config', ['config/supervisor.yaml']),
        # `ros2 run ctrlz_ros supervisor` looks up <prefix>/lib/ctrlz_ros/supervisor: an
        # executable data file (it keeps its mode) works for pip and colcon alike. There is no
        # setup.cfg on purpose: its install_scripts=lib/<pkg> would make colcon put the console
        # scripts there too, as duplicates with the build python's absolute shebang; without
        # it they go to <prefix>/bin, on PATH.
        ('lib/' + package_name, ['scripts/supervisor']),
    ],
    install_requires=['setuptools'],
    # `colcon test` runs pytest for packages that declare it; here, the whole suite (pytest.ini).
    extras_require={'test': ['pytest']},
    zip_safe=True,
    maintainer='ctrlz developers',
    maintainer_email='dev@ctrlz.invalid',
    description='The ctrlz supervisor node.',
    license='Apache-2.0',
    # Console scripts start with `#!/usr/bin/env python3`, whichever python builds them (colcon's
    # own venv, say), so that they run the python that sourced the workspace, as the lib/ ones do.
    options={'build_scripts': {'executable': '/usr/bin/env python3'}},
    entry_points={
        'console_scripts': [
            'ctrlz-supervisor = ctrlz_ros.supervisor_main:main',
            'ctrlz = ctrlz_ros.cli.main:main',
        ],
    },
)
