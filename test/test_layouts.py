"""
The Foxglove and PlotJuggler layouts name only topics and fields that a demo bag has.

``config/foxglove/ebac.json`` (Foxglove's layout JSON: ``configById``, a mosaic ``layout``)
and ``config/plotjuggler/ebac.xml`` (PlotJuggler 3's ``<root><tabbed_widget>...``) are checked
against the bag of the session's ``ebac_demo`` run (``demo_bag`` in conftest.py, the one that
test_analyze_demo.py reads too). The channels and the ROS 2 message definitions come from the
bag's MCAP summary and schemas (``mcap``), parsed here into a field tree; each message path of
a layout is resolved in that tree:

* Foxglove: ``/topic.field[index].field``, slices ``[a:b]`` and filters ``{field==value}``;
  a Plot series and an x-axis path must end on a number.
* PlotJuggler names a series ``/topic/field/sub[index]``, except for the message types its
  ROS parser special-cases (PlotJuggler ``plotjuggler_plugins/ParserROS/ros_parser.cpp``):
  ``sensor_msgs/JointState`` gives ``/topic/<name[i]>/position`` (also velocity, effort) for
  each i below both lengths, and ``diagnostic_msgs/DiagnosticArray`` gives
  ``/topic/<hardware_id>/<name>/level`` (also ``message`` and each key). Those names come from
  the messages, so they are checked against the decoded messages of the bag.

Where a Foxglove series indexes a JointState array, its label must start with the name at that
index in the bag, so an index that points at the wrong record fails. The resolvers are shown
to report made-up paths as missing.
"""

import copy
import json
from pathlib import Path
import re
import xml.etree.ElementTree as ElementTree

from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
import pytest

pytestmark = pytest.mark.e2e

REPO = Path(__file__).resolve().parent.parent
FOXGLOVE_LAYOUT = REPO / 'config' / 'foxglove' / 'ebac.json'
PLOTJUGGLER_LAYOUT = REPO / 'config' / 'plotjuggler' / 'ebac.xml'

PRIMITIVES = frozenset((
    'bool', 'byte', 'char', 'float32', 'float64', 'int8', 'uint8', 'int16', 'uint16', 'int32',
    'uint32', 'int64', 'uint64', 'string', 'wstring'))
NUMERIC = PRIMITIVES - {'string', 'wstring'}
JOINT_STATE = 'sensor_msgs/msg/JointState'
DIAGNOSTIC_ARRAY = 'diagnostic_msgs/msg/DiagnosticArray'
#: Panel types of Foxglove's layout JSON (the part of a panel id before the "!").
FOXGLOVE_PANEL_TYPES = frozenset((
    'Plot', '3D', 'DiagnosticSummary', 'DiagnosticStatusPanel', 'RawMessages', 'Tab',
    'StateTransitions', 'Table', 'Indicator', 'Gauge'))


class PathError(ValueError):
    """A message path that does not resolve in the bag's message definitions."""


# -- the bag: channels, schemas, a field tree --------------------------------------------------

def _normalize(type_name, package):
    """Return ``pkg/msg/Type`` for ``pkg/Type``, ``pkg/msg/Type`` or a same-package ``Type``."""
    parts = type_name.split('/')
    if len(parts) == 1:
        parts = [package, parts[0]]
    if len(parts) == 2:
        parts = [parts[0], 'msg', parts[1]]
    return '/'.join(parts)


def parse_msgdef(root_name, text):
    """
    Return ``{type: {field: (base type, is array)}}`` from a ros2msg schema text.

    The text is the root type's definition, then each dependency after a line of ``=`` and
    ``MSG: pkg/Type`` (as rosbag2 writes it). Constants and comments are skipped.
    """
    types = {}
    sections = re.split(r'^=+\s*$', text, flags=re.MULTILINE)
    for index, section in enumerate(sections):
        lines = section.strip().splitlines()
        name = root_name
        if index > 0:
            header = lines.pop(0).strip()
            assert header.startswith('MSG: '), header
            name = header[len('MSG: '):]
        package = name.split('/')[0]
        fields = {}
        for line in lines:
            line = line.split('#', 1)[0].strip()
            if not line:
                continue
            type_token, rest = line.split(None, 1)
            if re.match(r'\w+\s*=', rest):
                continue    # a constant: NAME=value
            field_name = rest.split()[0]
            is_array = '[' in type_token
            base = re.sub(r'\[.*\]$', '', type_token)
            base = re.sub(r'<=\d+$', '', base)    # bounded strings
            if base not in PRIMITIVES:
                base = _normalize(base, package)
            fields[field_name] = (base, is_array)
        types[_normalize(name, package)] = fields
    return types


class Bag:
    """The channels, message definitions and (on demand) decoded messages of an MCAP bag."""

    def __init__(self, path):
        self.path = Path(path)
        with open(self.path, 'rb') as stream:
            summary = make_reader(stream).get_summary()
        counts = summary.statistics.channel_message_counts
        self.topic_types = {}
        self.message_counts = {}
        self.types = {}
        for channel_id, channel in summary.channels.items():
            schema = summary.schemas[channel.schema_id]
            assert schema.encoding == 'ros2msg', schema.encoding
            type_name = _normalize(schema.name, schema.name.split('/')[0])
            self.topic_types[channel.topic] = type_name
            self.message_counts[channel.topic] = counts.get(channel_id, 0)
            self.types.update(parse_msgdef(type_name, schema.data.decode()))
        self._messages = {}

    def messages(self, topic):
        """Return the decoded messages of ``topic`` (mcap_ros2), cached."""
        if topic not in self._messages:
            with open(self.path, 'rb') as stream:
                reader = make_reader(stream, decoder_factories=[DecoderFactory()])
                self._messages[topic] = [
                    msg for _schema, _channel, _message, msg
                    in reader.iter_decoded_messages(topics=[topic])]
        return self._messages[topic]

    def field(self, type_name, name, where):
        """Return ``(base type, is array)`` of field ``name`` of ``type_name``."""
        fields = self.types.get(type_name)
        if fields is None:
            raise PathError(f'{where}: {type_name} is not a message type')
        if name not in fields:
            raise PathError(f'{where}: {type_name} has no field {name!r} '
                            f'(it has {", ".join(fields)})')
        return fields[name]


# -- Foxglove message paths --------------------------------------------------------------------

_FOXGLOVE_TOKEN = re.compile(
    r'\.(?P<field>[A-Za-z_]\w*)'
    r'|\.@(?P<modifier>\w+)'
    r'|\[(?P<index>-?\d+)\]'
    r'|\[(?P<slice>-?\d*:-?\d*)\]'
    r'|\{(?P<filter>[A-Za-z_]\w*)\s*==\s*(?P<value>[^}]+)\}')


def resolve_foxglove(bag, path):
    """
    Resolve a Foxglove message path; return ``(topic, leaf type, is array)``.

    ``leaf type`` is a primitive or a message type; ``is array`` tells whether the path ends on
    an array that is not indexed. Raises :class:`PathError` when the path does not resolve.
    """
    match = re.match(r'/[^.\[{]*', path)
    if not match or match.group() not in bag.topic_types:
        raise PathError(f'{path}: no topic {match.group() if match else path!r} in the bag')
    topic = match.group()
    current, is_array = bag.topic_types[topic], False
    pos = match.end()
    while pos < len(path):
        token = _FOXGLOVE_TOKEN.match(path, pos)
        if not token:
            raise PathError(f'{path}: cannot parse {path[pos:]!r}')
        pos = token.end()
        if token.group('field'):
            if is_array:
                raise PathError(f'{path}: field {token.group("field")!r} of an array '
                                '(index or slice it first)')
            current, is_array = bag.field(current, token.group('field'), path)
        elif token.group('modifier'):
            continue    # .@derivative and the like act on the value, not the path
        elif token.group('index') is not None or token.group('slice') is not None:
            if not is_array:
                raise PathError(f'{path}: {token.group()} on {current}, which is not an array')
            is_array = False
        elif token.group('filter'):
            if is_array or current in PRIMITIVES:
                raise PathError(f'{path}: filter {token.group()} needs a message')
            bag.field(current, token.group('filter'), path)
    return topic, current, is_array


def foxglove_panels(layout):
    """Return ``{panel id: config}`` and the panel ids the mosaic layouts (and tabs) place."""
    configs = layout['configById']
    placed = []

    def walk(node):
        if node is None:
            return
        if isinstance(node, str):
            placed.append(node)
            if node.split('!')[0] == 'Tab':
                for tab in configs[node]['tabs']:
                    walk(tab.get('layout'))
            return
        assert node['direction'] in ('row', 'column'), node
        walk(node['first'])
        walk(node['second'])

    walk(layout['layout'])
    return configs, placed


def foxglove_paths(configs):
    """Yield ``(panel id, role, path, label)`` for every message path the panels name."""
    for panel_id, config in configs.items():
        kind = panel_id.split('!')[0]
        if kind in ('Plot', 'StateTransitions'):
            for series in config['paths']:
                yield panel_id, 'series', series['value'], series.get('label')
            if config.get('xAxisVal') in ('custom', 'currentCustom'):
                yield panel_id, 'x axis', config['xAxisPath']['value'], None
        elif kind == 'RawMessages':
            yield panel_id, 'raw', config['topicPath'], None
        elif kind in ('DiagnosticSummary', 'DiagnosticStatusPanel'):
            yield panel_id, 'diagnostics', config['topicToRender'], None
        elif kind == '3D':
            for topic in config['topics']:
                yield panel_id, 'topic', topic, None


def check_foxglove_path(bag, role, path, label):
    """Resolve one path of a panel; raise :class:`PathError` for anything a bag lacks."""
    topic, leaf, is_array = resolve_foxglove(bag, path)
    if bag.message_counts[topic] == 0:
        raise PathError(f'{path}: the bag has no message on {topic}')
    if role in ('series', 'x axis'):
        if leaf not in NUMERIC:
            raise PathError(f'{path}: ends on {leaf}, not a number')
        if is_array:
            raise PathError(f'{path}: ends on an array; index it or slice it ([:])')
    if role == 'diagnostics' and bag.topic_types[topic] != DIAGNOSTIC_ARRAY:
        raise PathError(f'{path}: {bag.topic_types[topic]} is not a DiagnosticArray')
    indexed = re.fullmatch(r'(/[^.]+)\.(position|velocity|effort)\[(\d+)\]', path)
    if indexed and bag.topic_types[topic] == JOINT_STATE:
        field, index = indexed.group(2), int(indexed.group(3))
        for msg in bag.messages(topic):
            values = getattr(msg, field)
            if index >= len(values):
                raise PathError(f'{path}: {topic} has only {len(values)} values in {field} '
                                f'(names {list(msg.name)})')
            if label is not None and label.split(' ')[0] != msg.name[index]:
                raise PathError(f'{path}: index {index} is {msg.name[index]!r} in the bag, '
                                f'but the label says {label!r}')


# -- PlotJuggler series names ------------------------------------------------------------------

def plotjuggler_special_names(bag, topic):
    """Return the series names PlotJuggler makes of a JointState or DiagnosticArray topic."""
    names = set()
    type_name = bag.topic_types[topic]
    for msg in bag.messages(topic):
        if type_name == JOINT_STATE:
            for field in ('position', 'velocity', 'effort'):
                values = getattr(msg, field)
                for i in range(min(len(msg.name), len(values))):
                    names.add(f'{topic}/{msg.name[i]}/{field}')
            names.update(f'{topic}/header/{leaf}'
                         for leaf in ('stamp/sec', 'stamp/nanosec', 'frame_id'))
        else:
            for status in msg.status:
                prefix = (f'{topic}/{status.hardware_id}/{status.name}' if status.hardware_id
                          else f'{topic}/{status.name}')
                names.update(f'{prefix}/{key}' for key in
                             ['level', 'message'] + [kv.key for kv in status.values])
    return names


def resolve_plotjuggler(bag, name):
    """Return the topic of a PlotJuggler series name; raise :class:`PathError` if it has none."""
    topics = [t for t in bag.topic_types if name.startswith(t + '/')]
    if not topics:
        raise PathError(f'{name}: no topic of the bag is a prefix')
    topic = max(topics, key=len)
    if bag.message_counts[topic] == 0:
        raise PathError(f'{name}: the bag has no message on {topic}')
    type_name = bag.topic_types[topic]
    if type_name in (JOINT_STATE, DIAGNOSTIC_ARRAY):
        if name not in plotjuggler_special_names(bag, topic):
            raise PathError(f'{name}: PlotJuggler makes no such series of {type_name} '
                            f'on {topic} from the messages in the bag')
        return topic
    current, is_array = type_name, False
    for part in name[len(topic) + 1:].split('/'):
        match = re.fullmatch(r'([A-Za-z_]\w*)(?:\[(\d+)\])?', part)
        if not match:
            raise PathError(f'{name}: cannot parse {part!r} (arrays are field[i])')
        if is_array or current in PRIMITIVES:
            raise PathError(f'{name}: {part!r} below {current}')
        current, is_array = bag.field(current, match.group(1), name)
        if match.group(2) is not None:
            if not is_array:
                raise PathError(f'{name}: {match.group(1)} is not an array')
            is_array = False
        elif is_array:
            raise PathError(f'{name}: {match.group(1)} is an array: PlotJuggler names its '
                            f'items {match.group(1)}[i]')
    if current not in NUMERIC:
        raise PathError(f'{name}: ends on {current}, not a number')
    return topic


def plotjuggler_curves(root):
    """Yield ``(plot mode, curve element)`` for every curve of the layout."""
    for plot in root.iter('plot'):
        for curve in plot.iter('curve'):
            yield plot.get('mode'), curve


# -- fixtures ----------------------------------------------------------------------------------

@pytest.fixture(scope='module')
def bag(demo_bag):
    """Return the ``paper`` preset's :class:`Bag` of the session's demo (conftest.py)."""
    return Bag(demo_bag('paper'))


@pytest.fixture(scope='module')
def foxglove_layout():
    """Return the Foxglove layout, parsed."""
    return json.loads(FOXGLOVE_LAYOUT.read_text(encoding='utf-8'))


@pytest.fixture(scope='module')
def plotjuggler_root():
    """Return the root element of the PlotJuggler layout."""
    return ElementTree.parse(PLOTJUGGLER_LAYOUT).getroot()


# -- Foxglove ----------------------------------------------------------------------------------

def test_foxglove_layout_places_every_panel_it_configures(foxglove_layout):
    for key in ('configById', 'layout', 'globalVariables', 'userNodes', 'playbackConfig'):
        assert key in foxglove_layout, key
    configs, placed = foxglove_panels(foxglove_layout)
    assert sorted(placed) == sorted(configs), 'every panel placed once, and only those'
    assert {p.split('!')[0] for p in configs} <= FOXGLOVE_PANEL_TYPES
    for panel_id, config in configs.items():
        if panel_id.startswith('Plot!'):
            assert config['xAxisVal'] in ('timestamp', 'custom', 'currentCustom'), panel_id
            assert all(s['timestampMethod'] == 'receiveTime' for s in config['paths']), \
                f'{panel_id}: header stamps are sim time, receive times are wall time; ' \
                'mixing them in one plot misplaces one of them'


def test_foxglove_layout_names_only_what_the_demo_bag_has(bag, foxglove_layout):
    configs, _placed = foxglove_panels(foxglove_layout)
    checked = {}
    problems = []
    for panel_id, role, path, label in foxglove_paths(configs):
        try:
            check_foxglove_path(bag, role, path, label)
        except PathError as err:
            problems.append(f'{panel_id} ({role}): {err}')
        checked.setdefault(path.split('.')[0], []).append(path)
    assert not problems, '\n'.join(problems)
    # The layout shows what the issue asks for: the step response, the gains, the poles
    # (latest and trail), damping and bandwidth, the markers and the diagnostics.
    for topic in ('/ebac_controller/state', '/effort_controller/commands', '/joint_states',
                  '/dpm_monitor/poles', '/dpm_monitor/dominant', '/dpm_monitor/markers',
                  '/diagnostics', '/ebac_controller/config'):
        assert topic in checked, topic
    modes = {c.get('xAxisVal') for c in configs.values() if 'xAxisVal' in c}
    assert {'custom', 'currentCustom', 'timestamp'} <= modes


def test_foxglove_diagnostics_detail_selects_a_status_the_nodes_publish(bag, foxglove_layout):
    statuses = {(s.hardware_id, s.name) for msg in bag.messages('/diagnostics')
                for s in msg.status}
    details = [c for p, c in foxglove_layout['configById'].items()
               if p.startswith('DiagnosticStatusPanel!')]
    assert details
    for config in details:
        assert (config['selectedHardwareId'], config['selectedName']) in statuses


def _stamp_ns(header):
    return header.stamp.sec * 1_000_000_000 + header.stamp.nanosec


def test_the_markers_topic_is_in_the_bag_because_the_recorder_subscribes(bag):
    # The monitor publishes ~/markers only while something subscribes; mcap_recorder does. Its
    # writer may learn of the recorder's reader after the run has started, the demo stops the
    # nodes once the poles are recorded, and the markers' QoS keeps the last 10 for RViz (a
    # marker lost in transit may be gone when the repair is asked for). So: markers of most
    # pole reports, each with the stamp of one, in order.
    assert bag.topic_types['/dpm_monitor/markers'] == 'visualization_msgs/msg/MarkerArray'
    poles = [_stamp_ns(msg.header) for msg in bag.messages('/dpm_monitor/poles')]
    markers = [_stamp_ns(msg.markers[0].header) for msg in bag.messages('/dpm_monitor/markers')]
    assert len(markers) >= len(poles) // 2, (len(markers), len(poles))
    assert set(markers) <= set(poles)
    assert markers == sorted(set(markers))


@pytest.mark.parametrize('path, role, label, reason', [
    ('/ebac_controller/state.positon[1]', 'series', None, 'no field'),
    ('/no_such_topic.data[0]', 'series', None, 'no topic'),
    ('/effort_controller/commands.data', 'series', None, 'ends on an array'),
    ('/effort_controller/commands.data[0].x', 'series', None, 'not a message type'),
    ('/joint_states.name[0]', 'series', None, 'not a number'),
    ('/joint_states.header.stamp[0]', 'series', None, 'not an array'),
    ('/ebac_controller/state.position[13]', 'series', None, 'has only 13 values'),
    ('/dpm_monitor/dominant.velocity[0]', 'series', None, 'has only 0 values'),
    ('/ebac_controller/state.position[1]', 'series', 'k_v (K_v(e))', "index 1 is 'k_p'"),
    ('/dpm_monitor/poles', 'diagnostics', None, 'not a DiagnosticArray'),
])
def test_the_foxglove_resolver_reports_made_up_paths(bag, path, role, label, reason):
    with pytest.raises(PathError, match=re.escape(reason)):
        check_foxglove_path(bag, role, path, label)


def test_the_foxglove_resolver_reports_a_topic_without_messages(bag):
    # Whether a short demo bag has a /parameter_events message is a matter of timing, so the
    # empty topic is made here: the same bag with /joint_states' count set to 0.
    empty = copy.copy(bag)
    empty.message_counts = dict(bag.message_counts, **{'/joint_states': 0})
    check_foxglove_path(bag, 'series', '/joint_states.position[0]', None)
    with pytest.raises(PathError, match='no message'):
        check_foxglove_path(empty, 'series', '/joint_states.position[0]', None)


# -- PlotJuggler -------------------------------------------------------------------------------

def test_plotjuggler_layout_is_well_formed(plotjuggler_root):
    root = plotjuggler_root
    assert root.tag == 'root'
    tabbed = root.find('tabbed_widget')
    assert tabbed is not None and tabbed.get('parent') == 'main_window'
    tabs = tabbed.findall('Tab')
    assert tabs
    for splitter in root.iter('DockSplitter'):
        children = [c for c in splitter if c.tag in ('DockSplitter', 'DockArea')]
        assert int(splitter.get('count')) == len(children)
        sizes = [float(s) for s in splitter.get('sizes').split(';')]
        assert len(sizes) == len(children) and abs(sum(sizes) - 1.0) < 1e-3
        assert splitter.get('orientation') in ('-', '|')
    for area in root.iter('DockArea'):
        assert len(area.findall('plot')) == 1
    for mode, curve in plotjuggler_curves(root):
        assert mode in ('TimeSeries', 'XYPlot')
        xy = curve.get('curve_x') is not None and curve.get('curve_y') is not None
        assert xy == (mode == 'XYPlot'), curve.attrib
        assert re.fullmatch(r'#[0-9a-f]{6}', curve.get('color'))


def test_plotjuggler_layout_names_only_what_the_demo_bag_has(bag, plotjuggler_root):
    problems = []
    used = set()
    for mode, curve in plotjuggler_curves(plotjuggler_root):
        names = ([curve.get('curve_x'), curve.get('curve_y')] if mode == 'XYPlot'
                 else [curve.get('name')])
        for name in names:
            try:
                used.add(resolve_plotjuggler(bag, name))
            except PathError as err:
                problems.append(str(err))
    assert not problems, '\n'.join(problems)
    assert {'/ebac_controller/state', '/effort_controller/commands', '/joint_states',
            '/dpm_monitor/poles', '/dpm_monitor/dominant', '/diagnostics'} <= used
    # The ROS 2 subscriber's saved selection: the topics the curves need, all in the bag. Its
    # parser reads every element; an absent one would mean 0 or false (max_array_size 0).
    plugin = plotjuggler_root.find("Plugins/plugin[@ID='ROS2 Topic Subscriber']")
    assert plugin is not None
    selected = set(plugin.find('selected_topics').get('value').split(';'))
    assert used <= selected <= set(bag.topic_types)
    for element in ('use_header_stamp', 'discard_large_arrays', 'max_array_size',
                    'boolean_strings_to_number', 'remove_suffix_from_strings'):
        assert plugin.find(element) is not None, element
    assert int(plugin.find('max_array_size').get('value')) >= 9


def test_plotjuggler_s_plane_plots_real_against_imaginary_part(plotjuggler_root):
    xy = [c for mode, c in plotjuggler_curves(plotjuggler_root) if mode == 'XYPlot']
    assert xy
    for curve in xy:
        assert curve.get('curve_x').endswith('/position'), 'x = Re (position)'
        assert curve.get('curve_y').endswith('/velocity'), 'y = Im (velocity)'
        assert curve.get('curve_x').rsplit('/', 1)[0] == curve.get('curve_y').rsplit('/', 1)[0]


@pytest.mark.parametrize('name, reason', [
    ('/ebac_controller/state/k_p/velocity', 'no such series'),    # velocity is empty
    ('/joint_states/elbow_joint/position', 'no such series'),
    ('/effort_controller/commands/data.0', 'cannot parse'),     # PlotJuggler 2 naming
    ('/effort_controller/commands/data', 'is an array'),
    ('/effort_controller/commands/layout/dim[0]/label', 'not a number'),
    ('/clock/clock/sec/x', 'below'),
    ('/diagnostics/ebac_ros/dpm_monitor/level', 'no such series'),
    ('/nowhere/data[0]', 'no topic'),
])
def test_the_plotjuggler_resolver_reports_made_up_names(bag, name, reason):
    with pytest.raises(PathError, match=re.escape(reason)):
        resolve_plotjuggler(bag, name)


def test_the_resolvers_accept_what_the_players_make(bag):
    # Counterparts of the made-up names: valid paths the layouts do not use.
    assert resolve_plotjuggler(bag, '/effort_controller/commands/layout/data_offset') == \
        '/effort_controller/commands'
    assert resolve_plotjuggler(bag, '/clock/clock/sec') == '/clock'
    assert resolve_plotjuggler(bag, '/joint_states/header/stamp/sec') == '/joint_states'
    assert resolve_foxglove(bag, '/diagnostics.status[:]{level==2}.message') == \
        ('/diagnostics', 'string', False)
    assert resolve_foxglove(bag, '/dpm_monitor/markers.markers[0].points[:].x') == \
        ('/dpm_monitor/markers', 'float64', False)
