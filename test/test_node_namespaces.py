"""
The params-file keys the launch's check applies are the ones rcl applies, in every namespace.

:func:`ebac_ros.preset.key_matches` decides, without ROS, which blocks of a params file a
node in a namespace takes (``/**``, ``/**/joint_sim``, ``/*/joint_sim``, ``/arm1/joint_sim``,
a bare ``joint_sim``); here rclpy itself loads one file of such blocks into nodes in the root
and under namespaces, and the two must agree, block by block, and on which block wins.
"""

from ebac_ros.preset import full_name, key_matches
import pytest
import rclpy
import yaml

pytestmark = pytest.mark.node

KEYS = ('/**', '/**/joint_sim', 'joint_sim', '/joint_sim', '/*/joint_sim', '/arm1/joint_sim',
        '/arm1/*', '/a/b/joint_sim', '/**/b/joint_sim', '/arm2/joint_sim', '/**/ebac_controller')


@pytest.mark.parametrize('namespace', ['/', '/arm1', '/a/b'])
def test_key_matches_agrees_with_rcl(context, tmp_path, namespace):
    # One parameter per key, named after its position, and one that every key sets: the
    # block that wins it is the last one that applies (file order).
    doc = {key: {'ros__parameters': {f'p{i}': float(i), 'last': float(i)}}
           for i, key in enumerate(KEYS)}
    path = tmp_path / 'keys.yaml'
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    args = ['--ros-args', '--params-file', str(path), '-r', f'__ns:={namespace}']
    ctx = rclpy.Context()
    rclpy.init(context=ctx, args=args)
    try:
        node = rclpy.create_node('joint_sim', context=ctx,
                                 automatically_declare_parameters_from_overrides=True)
        applied = {name for name in node.get_parameters_by_prefix('') if name.startswith('p')}
        last = node.get_parameter('last').value if node.has_parameter('last') else None
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)
    fqn = full_name(namespace, 'joint_sim')
    ours = [i for i, key in enumerate(KEYS) if key_matches(key, fqn)]
    assert applied == {f'p{i}' for i in ours}, (fqn, sorted(applied), ours)
    assert last == (float(ours[-1]) if ours else None)
