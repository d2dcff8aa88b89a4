"""Parameters declared from the preset table: descriptors, read-back and readable refusals."""

import math

from ebac_ros.core.errors import EbacValueError
from ebac_ros.nodes.params import (check_parameter, check_value, declare_from_table,
                                   descriptor_for, read_all, TableParameters)
from ebac_ros.preset import defaults, PARAMETERS, ParamSpec
from ebac_ros.wire.config import config_text, ConfigRecord, parse_config
import pytest
from rclpy.node import Node
from rclpy.parameter import Parameter
import yaml

pytestmark = pytest.mark.node

TABLE = PARAMETERS['ebac_controller']


class _TableNode(TableParameters, Node):
    parameter_table = TABLE

    def __init__(self, **kwargs):
        super().__init__('table_node', **kwargs)   # TableParameters declares TABLE


@pytest.fixture
def node(context):
    n = _TableNode(context=context)
    yield n
    n.destroy_node()


def test_descriptor_of_a_double_has_its_range_and_type():
    d = descriptor_for('k_pf', TABLE['k_pf'])
    assert d.type == Parameter.Type.DOUBLE.value
    assert d.floating_point_range[0].from_value == TABLE['k_pf'].min_value
    assert d.floating_point_range[0].to_value == TABLE['k_pf'].max_value
    assert not d.integer_range
    assert d.read_only is False


def test_descriptor_of_an_integer_has_an_integer_range():
    spec = PARAMETERS['joint_sim']['substeps']
    d = descriptor_for('substeps', spec)
    assert d.type == Parameter.Type.INTEGER.value
    assert (d.integer_range[0].from_value, d.integer_range[0].to_value) == (1, 1000)
    assert d.read_only is True


def test_descriptor_of_a_choice_lists_the_choices():
    d = descriptor_for('law', TABLE['law'])
    assert d.type == Parameter.Type.STRING.value
    assert 'ebac' in d.description and 'fixed' in d.description
    assert d.additional_constraints == 'one of: ebac, fixed'


def test_declare_and_read_back_the_paper_defaults(node):
    values = read_all(node, TABLE)
    assert values == defaults('ebac_controller')
    assert node.describe_parameter('alpha').floating_point_range[0].to_value == 1e6
    assert node.describe_parameter('joints').read_only


def test_overrides_replace_the_defaults(context):
    n = Node('override_node', context=context)
    try:
        declare_from_table(n, TABLE, overrides={'k_pf': 80.0})
        assert n.get_parameter('k_pf').value == 80.0
    finally:
        n.destroy_node()


def test_a_wrong_start_value_names_the_parameter(context):
    n = Node('bad_start', context=context,
             parameter_overrides=[Parameter('alpha', value=5)])
    try:
        with pytest.raises(EbacValueError, match='alpha') as err:
            declare_from_table(n, TABLE)
        assert '5.0' in str(err.value)
    finally:
        n.destroy_node()


def test_a_nan_start_value_is_refused(context):
    n = Node('nan_start', context=context,
             parameter_overrides=[Parameter('beta', value=math.nan)])
    try:
        with pytest.raises(EbacValueError, match='beta'):
            declare_from_table(n, TABLE)
    finally:
        n.destroy_node()


def test_rclpy_alone_refuses_a_wrong_type_without_naming_it(context):
    # Why TableParameters exists: the bare rclpy reason does not say which parameter.
    n = Node('plain', context=context)
    try:
        declare_from_table(n, TABLE)
        result = Node.set_parameters_atomically(n, [Parameter('alpha', value=5)])
        assert not result.successful
        assert 'alpha' not in result.reason
    finally:
        n.destroy_node()


@pytest.mark.parametrize('name, value, words', [
    ('alpha', 5, ('alpha', 'double', '5.0')),
    ('alpha', 'five', ('alpha', 'double', 'string')),
    ('alpha', math.nan, ('alpha', 'finite')),
    ('alpha', math.inf, ('alpha', 'finite')),
    ('k_pf', -1.0, ('k_pf', 'minimum')),
    ('law', 'adaptive', ('law', 'ebac, fixed')),
    ('law', 1, ('law', 'expected a string, got an integer 1',
                "quote it to make it a string: '1'")),
    ('joints', ['a', 'b'], ('joints', 'read-only')),
])
def test_a_bad_request_is_refused_by_name_and_changes_nothing(node, name, value, words):
    before = node.get_parameter(name).value
    for result in (node.set_parameters([Parameter(name, value=value)])[0],
                   node.set_parameters_atomically([Parameter(name, value=value)])):
        assert not result.successful
        assert result.reason.startswith(f'{name}: ')
        for word in words:
            assert word in result.reason
    assert node.get_parameter(name).value == before


def test_an_atomic_request_with_one_bad_value_sets_none(node):
    result = node.set_parameters_atomically([Parameter('k_pf', value=80.0),
                                             Parameter('k_vf', value=-2.0)])
    assert not result.successful and 'k_vf' in result.reason
    assert node.get_parameter('k_pf').value == 70.0


def test_a_good_request_is_set(node):
    assert node.set_parameters([Parameter('alpha', value=5.0)])[0].successful
    assert node.get_parameter('alpha').value == 5.0


def test_check_value_accepts_the_edges_and_refuses_just_outside():
    spec = ParamSpec(1.0, 'x', 0.0, 2.0)
    assert check_value('x', spec, 0.0) is None
    assert check_value('x', spec, 2.0) is None
    assert 'maximum' in check_value('x', spec, 2.5)
    assert check_parameter({'x': spec}, Parameter('other', value=5)) is None


@pytest.mark.parametrize('stamp_ns, reset_clock_ns', [
    (None, None), (0, None), (1_234_567_890_123, None), (0, 1_797_000_000_123_456_789)])
def test_a_record_made_in_two_parts_is_the_yaml_of_the_whole_record(stamp_ns, reset_clock_ns):
    # The controller makes the body where a change is accepted and adds sequence and stamp
    # at the sample: the text must be what one safe_dump of the record gives (a real-time
    # reset's record also has its clock time, a key only then).
    parameters = dict(defaults('ebac_controller'), joints=['a: b', "it's"], law='ebac',
                      effort_limit=1e300, guard_error_range=-0.0, odd='null')
    record = ConfigRecord('/ns/ebac_controller', 7, stamp_ns, parameters, reset_clock_ns)
    content = {'node': record.node, 'sequence': 7, 'stamp_ns': stamp_ns,
               'parameters': {k: list(v) if isinstance(v, (list, tuple)) else v
                              for k, v in parameters.items()}}
    if reset_clock_ns is not None:
        content['reset_clock_ns'] = reset_clock_ns
    whole = yaml.safe_dump(content, sort_keys=True)
    assert config_text(record) == whole
    assert parse_config(whole) == ConfigRecord('/ns/ebac_controller', 7, stamp_ns,
                                               yaml.safe_load(whole)['parameters'],
                                               reset_clock_ns)


def test_the_recorders_default_topics_are_every_topic_of_the_qos_contract():
    # param_tables states the default without ROS; the nodes' QoS table is the same topics
    from ebac_ros.nodes.qos import TOPIC_QOS
    from ebac_ros.param_tables import MCAP_RECORDER
    from ebac_ros.wire import topics
    assert MCAP_RECORDER['topics'].default == [topics.relative(t) for t in TOPIC_QOS]
