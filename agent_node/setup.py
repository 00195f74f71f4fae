from setuptools import setup

package_name = 'agent_node'

setup(
    name=package_name,
    version='0.1.0',
    packages=[package_name],
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/launch', ['launch/supervised_training.launch.py']),
        ('share/' + package_name + '/config', ['config/trainer.yaml']),
        # `ros2 run agent_node trainer` looks up <prefix>/lib/agent_node/trainer (see
        # ctrlz_ros/setup.py for why there is no setup.cfg).
        ('lib/' + package_name, ['scripts/trainer']),
    ],
    install_requires=['setuptools'],
    # colcon test then runs pytest here, which finds nothing: the suite runs under ctrlz_ros
    # (its pytest.ini). Without it colcon's unittest discovery would import testing.py.
    extras_require={'test': ['pytest']},
    zip_safe=True,
    maintainer='ctrlz developers',
    maintainer_email='dev@ctrlz.invalid',
    description='The ctrlz trainer node.',
    license='Apache-2.0',
    # Console scripts start with `#!/usr/bin/env python3`, whichever python builds them (colcon's
    # own venv, say), so that they run the python that sourced the workspace, as the lib/ ones do.
    options={'build_scripts': {'executable': '/usr/bin/env python3'}},
    entry_points={
        'console_scripts': [
            'ctrlz-trainer = agent_node.trainer_main:main',
        ],
    },
)
