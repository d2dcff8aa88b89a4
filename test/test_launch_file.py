"""
Static checks of launch/ebac.launch.py.

The launch packages are not on PyPI, so the file cannot be run here. These tests parse it
with ``ast`` and check only what the source says: it compiles, defines
``generate_launch_description``, declares the ``preset`` and ``record`` arguments with their
defaults, and starts the four node executables of this package, each with a parameters file.
Whether `ros2 launch` actually runs it is checked only on a real ROS 2 install.
"""

import ast
from pathlib import Path

import pytest
import yaml

REPO_ROOT = Path(__file__).resolve().parent.parent
LAUNCH_FILE = REPO_ROOT / 'launch' / 'ebac.launch.py'
NODES = {'joint_sim', 'ebac_controller', 'dpm_monitor', 'mcap_recorder'}


def _tree():
    return ast.parse(LAUNCH_FILE.read_text(), filename=str(LAUNCH_FILE))


def _calls(tree, callee):
    for node in ast.walk(tree):
        if isinstance(node, ast.Call):
            func = node.func
            name = func.id if isinstance(func, ast.Name) else getattr(func, 'attr', None)
            if name == callee:
                yield node


def _keywords(call):
    return {kw.arg: kw.value for kw in call.keywords if kw.arg is not None}


def _constant(node):
    return node.value if isinstance(node, ast.Constant) else None


def test_compiles():
    compile(LAUNCH_FILE.read_text(), str(LAUNCH_FILE), 'exec')


def test_defines_generate_launch_description():
    functions = {
        node.name for node in _tree().body if isinstance(node, ast.FunctionDef)}
    assert 'generate_launch_description' in functions


@pytest.mark.parametrize('argument, default', [('preset', 'paper'), ('record', 'true')])
def test_declares_argument_with_default(argument, default):
    declared = {}
    for call in _calls(_tree(), 'DeclareLaunchArgument'):
        declared[_constant(call.args[0])] = _constant(_keywords(call).get('default_value'))
    assert declared.get(argument) == default, declared


def test_starts_the_four_nodes_with_a_parameters_file():
    executables = {}
    for call in _calls(_tree(), 'Node'):
        kwargs = _keywords(call)
        executable = _constant(kwargs.get('executable'))
        executables[executable] = kwargs
    assert set(executables) == NODES
    for executable, kwargs in executables.items():
        assert 'parameters' in kwargs, f'{executable} has no parameters'
        # The package is given as the module constant PACKAGE or as the literal name.
        package = kwargs.get('package')
        assert _constant(package) == 'ebac_ros' or (
            isinstance(package, ast.Name) and package.id == 'PACKAGE'), executable


def test_recorder_is_conditional_on_record():
    for call in _calls(_tree(), 'Node'):
        kwargs = _keywords(call)
        has_condition = 'condition' in kwargs
        assert has_condition == (_constant(kwargs['executable']) == 'mcap_recorder')


def test_default_preset_exists():
    assert (REPO_ROOT / 'config' / 'paper.yaml').is_file()


@pytest.mark.parametrize(
    'preset', sorted(path.name for path in (REPO_ROOT / 'config').glob('*.yaml')))
def test_preset_has_a_parameter_block_per_launched_node(preset):
    # The launch file names each node after its executable; the preset's top-level keys are
    # node names, so every launched node must find its ros__parameters block.
    content = yaml.safe_load((REPO_ROOT / 'config' / preset).read_text())
    for node in NODES:
        block = content.get(node, content.get('/' + node, {}))
        assert 'ros__parameters' in block, f'{preset}: no {node} block'
