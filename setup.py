"""Setuptools script of the ebac_ros ament_python package."""

from glob import glob

from setuptools import find_packages
from setuptools import setup

package_name = 'ebac_ros'

# Node executables and tools: `ros2 run ebac_ros <name>` finds them in lib/ebac_ros
# (setup.cfg points the scripts there), pip puts them in the venv's bin/.
_NODES = ('joint_sim', 'ebac_controller', 'ebac_loop', 'dpm_monitor', 'mcap_recorder',
          'mcap_player', 'mujoco_joint')
_TOOLS = (
    ('ebac_reproduce', 'ebac_ros.tools.reproduce:main'),
    ('ebac_demo', 'ebac_ros.tools.demo:main'),
    ('ebac_analyze', 'ebac_ros.tools.analyze:main'),
    ('ebac_recover_bag', 'ebac_ros.bag.recover:main'),
    ('ebac_tune', 'ebac_ros.tools.tune:main'),
)

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test', 'test.*', 'benchmarks', 'benchmarks.*']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config',
         sorted(glob('config/*.yaml')) + ['config/fastdds.xml']),
        # The MuJoCo plant's MJCF (nodes/mujoco_joint.py).
        ('share/' + package_name + '/config/mujoco', sorted(glob('config/mujoco/*.xml'))),
        ('share/' + package_name + '/launch', sorted(glob('launch/*.launch.py'))),
        # Viewer layouts (README: Viewing runs in Foxglove and PlotJuggler).
        ('share/' + package_name + '/config/foxglove', ['config/foxglove/ebac.json']),
        ('share/' + package_name + '/config/plotjuggler', ['config/plotjuggler/ebac.xml']),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='ebac_ros maintainers',
    maintainer_email='ebac-ros@example.com',
    description=('Error-based adaptive controller (E-BAC) with dynamic pole motion (DPM) '
                 'for ROS 2.'),
    license='Apache-2.0',
    tests_require=['pytest'],
    entry_points={
        'console_scripts': (
            [f'{name} = ebac_ros.nodes.{name}:main' for name in _NODES]
            + [f'{name} = {target}' for name, target in _TOOLS]
        ),
    },
)
