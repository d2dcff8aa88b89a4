"""
A corpus of damaged, split, converted and re-recorded bags against the analysis of the intact one.

Every bag is made here from one run of the core's sampled loop (the synthetic writer writes it
as the nodes publish it: config topics, the 9-field controller state, the monitor). For each the
test asserts the exit code of ``ebac_analyze``, which metrics are present, and that every number
present equals the one from the intact bag (or the core itself) to 1e-9.
"""

import math
from pathlib import Path
import shutil
import subprocess
import sys

from analyze_helpers import analyze_main, RESULT_KEYS
from ebac_ros.bag import bag_files, BagStream, BagWriter, message_counts, read_metadata
from ebac_ros.bag.recover import main as recover_main
from ebac_ros.core import analyze_poles, segment_metrics
from ebac_ros.preset import build_controller, build_model, build_profile, load_preset
from ebac_ros.tools.analysis.analyzer import analyze_bag
from ebac_ros.tools.analysis.output import bag_dict
from ebac_ros.tools.analysis.synthetic import CONFIG_NODES, RunBagWriter, sampled_run
from ebac_ros.tools.reproduce import reproduce
from mcap.reader import make_reader
import numpy as np
import pytest
from rosbags.highlevel import AnyReader

pytestmark = pytest.mark.node

VALUES = load_preset('paper')
MODEL = build_model(VALUES['joint_sim'])
EBAC = build_controller(VALUES['ebac_controller'])
CONVERT = Path(sys.executable).with_name('rosbags-convert')
STEPS = [(0.0, 1.0), (1.5, 2.0)]
#: Numbers of a segment compared with the intact bag's.
SEGMENT_NUMBERS = ('step_time_s', 'reference', 'initial_value', 'final_value', 'rise_time_s',
                   'settling_time_s', 'overshoot_pct', 'peak_value', 'peak_time_s',
                   'steady_state_error', 'zeta_t0', 'wn_t0_rad_s', 'bandwidth_t0_rad_s',
                   'margin_t0_rad_s', 'margin_t05_rad_s', 'poles_t0', 'poles_t05',
                   'dominant_t0', 'dominant_t05', 'pole_times_after_step_s')
STEP_METRICS = ('final_value', 'rise_time_s', 'settling_time_s', 'overshoot_pct', 'peak_value',
                'steady_state_error')


def write_run(path, run, values=VALUES, model=MODEL, events=(), config_after=0, **kwargs):
    """Write ``run`` with the synthetic writer (small chunks: many of them)."""
    kwargs.setdefault('chunk_size_bytes', 16384)
    writer = RunBagWriter(path, model, 0.01, **kwargs)
    if config_after:
        # a recorder that joined late: the transient-local configs reach it with the data
        first = sampled_slice(run, 0, config_after)
        writer.write_run(first)
        writer.configure({n: values[n] for n in CONFIG_NODES},
                         log_ns=writer.log_offset_ns + int(first.t[-1] * 1e9) + 1)
        writer.write_run(sampled_slice(run, config_after, len(run.t)))
    else:
        writer.configure({n: values[n] for n in CONFIG_NODES})
        writer.write_run(run, events=events)
    writer.close()
    return Path(path)


def sampled_slice(run, start, stop):
    """Return samples start..stop of a run (same type)."""
    from dataclasses import fields, replace
    return replace(run, **{f.name: getattr(run, f.name)[start:stop] for f in fields(run)})


@pytest.fixture(scope='module')
def run():
    return sampled_run(MODEL, EBAC, 3.0, 1e-3, steps=STEPS)


@pytest.fixture(scope='module')
def intact(tmp_path_factory, run):
    path = write_run(tmp_path_factory.mktemp('intact') / 'intact.mcap', run)
    doc, _err = analyze_main(path)
    assert doc['problems'] == [] and doc['complete'] is True
    return path, doc


#: The bound the analysis states with a metric computed across gaps (bounds.py).
BOUND_KEYS = {'rise_time_s': 'rise_time_bound_s', 'settling_time_s': 'settling_time_bound_s',
              'peak_time_s': 'peak_time_bound_s', 'peak_value': 'peak_value_bound',
              'overshoot_pct': 'overshoot_bound_pct'}


def _close(a, b, path, bound=0.0):
    if isinstance(b, dict):
        for key in b:
            _close(a[key], b[key], f'{path}.{key}')
    elif isinstance(b, list):
        assert isinstance(a, list) and len(a) == len(b), (path, a, b)
        for i, (x, y) in enumerate(zip(a, b)):
            _close(x, y, f'{path}[{i}]')
    elif a is not None:
        assert b is not None, f'{path}: {a} present, intact has null'
        if isinstance(b, str):
            assert a == b, path
        else:
            assert abs(a - b) <= 1e-9 * max(abs(b), 1.0) + bound, \
                f'{path}: {a!r} != {b!r} (bound {bound})'


def assert_numbers_from_intact(doc, intact_doc):
    """Every number present in ``doc`` equals the intact bag's (same segment by start time)."""
    for seg in doc['segments']:
        if seg['step_time_s'] is None:
            assert all(seg[k] is None for k in STEP_METRICS), seg
            continue
        twins = [s for s in intact_doc['segments'] if s['kind'] == seg['kind']
                 and abs(s['step_time_s'] - seg['step_time_s']) < 1e-12]
        assert len(twins) == 1, seg['step_time_s']
        for key in SEGMENT_NUMBERS:
            value, ref = seg[key], twins[0][key]
            if isinstance(value, list) and value == []:
                continue  # poles absent
            _close(value, ref, f'segment {seg["index"]}.{key}',
                   seg.get(BOUND_KEYS.get(key, ''), 0.0) or 0.0)
    steps = [s for s in doc['segments'] if s['kind'] == 'step']
    for key in RESULT_KEYS:
        if doc[key] not in (None, []):
            bound = steps[0].get(BOUND_KEYS.get(key, ''), 0.0) if steps else 0.0
            _close(doc[key], intact_doc[key], key, bound or 0.0)


def chunk_offsets(path):
    with open(path, 'rb') as stream:
        summary = make_reader(stream).get_summary()
    return sorted((c.chunk_start_offset, c.chunk_length, c.message_start_time)
                  for c in summary.chunk_indexes)


def test_intact_bag_equals_segment_metrics_of_the_run(intact, run):
    _path, doc = intact
    reference = segment_metrics(run.t, run.y, run.r)
    assert [s['kind'] for s in doc['segments']] == ['step', 'step']
    for seg, ref in zip(doc['segments'], reference):
        for name in STEP_METRICS + ('step_time_s', 'initial_value', 'peak_time_s'):
            assert seg[name] == pytest.approx(getattr(ref, name), rel=1e-9, abs=1e-12), name
    k = 1500 + 500
    report = analyze_poles(MODEL, float(run.k_p[k]), float(run.k_v[k]), float(run.x[k, 2]))
    assert doc['segments'][1]['poles_t05'] == [[p.real, p.imag] for p in report.poles]


def test_flipped_bytes_in_a_chunk(tmp_path, intact):
    path, intact_doc = intact
    data = bytearray(path.read_bytes())
    offsets = chunk_offsets(path)
    start, length, _t = offsets[len(offsets) // 3]
    middle = start + length // 2
    data[middle:middle + 16] = bytes(b ^ 0x5A for b in data[middle:middle + 16])
    bad = tmp_path / 'flipped.mcap'
    bad.write_bytes(bytes(data))
    doc, _err = analyze_main(bad, expect=1)
    assert doc['complete'] is False
    damage, = doc['integrity']['damage']
    assert damage['kind'] in ('crc', 'decompress') and damage['offset'] == start
    assert '/ebac_controller/state' in damage['topics']
    assert doc['integrity']['missing_messages']['/ebac_controller/state'] > 0
    gap, = doc['integrity']['sample_gaps_s']
    assert 0.0 < gap[0] < gap[1] < 1.5  # the chunk a third into the 3 s bag
    first, second = doc['segments'][0], doc['segments'][-1]
    # the lost chunk is a gap inside the first step, after it settled: the step goes on across
    # it and its metrics are given (equal to the intact bag's within their stated bounds)
    assert first['end'] == 'step' and first['gaps'] == 1
    assert all(first[k] is not None for k in STEP_METRICS)
    assert first['poles_t0'] != []  # the step itself was read
    assert second['whole'] and all(second[k] is not None for k in STEP_METRICS)
    assert_numbers_from_intact(doc, intact_doc)


@pytest.mark.parametrize('fraction', [0.1, 0.3, 0.55, 0.8, 0.999])
def test_truncated_bag(tmp_path, intact, fraction):
    path, intact_doc = intact
    data = path.read_bytes()
    cut = tmp_path / 'cut.mcap'
    cut.write_bytes(data[:int(len(data) * fraction)])
    doc, _err = analyze_main(cut, expect=1)
    assert doc['complete'] is False
    assert any('cut off' in p for p in doc['problems'])
    data_whole = all(doc['integrity']['ended'].values())
    assert data_whole == (fraction == 0.999)  # that cut is in the summary: the data is whole
    last = doc['last_stamp_s']
    for seg in doc['segments']:
        # a pole 'at t = 0.5 s' only with data at 0.5 s
        if seg['step_time_s'] + 0.5 > last + 1e-9:
            assert seg['poles_t05'] == [] and seg['pole_times_after_step_s'][1] is None
        if seg['end'] == 'end':
            assert seg['whole'] == data_whole
            assert all((seg[k] is None) != data_whole for k in STEP_METRICS)
    if last > 1.5:  # the first step's segment ended at the second step: whole
        assert doc['segments'][0]['whole'] and doc['rise_time_s'] is not None
    assert_numbers_from_intact(doc, intact_doc)


def test_corrupt_record_length(tmp_path, intact):
    path, intact_doc = intact
    data = bytearray(path.read_bytes())
    offsets = chunk_offsets(path)
    start, length, _t = offsets[len(offsets) // 2]
    # the chunk record's length field (after the opcode) says 1000 bytes more
    value = int.from_bytes(data[start + 1:start + 9], 'little') + 1000
    data[start + 1:start + 9] = value.to_bytes(8, 'little')
    bad = tmp_path / 'length.mcap'
    bad.write_bytes(bytes(data))
    doc, _err = analyze_main(bad, expect=1)
    damage, = doc['integrity']['damage']
    assert damage['kind'] == 'length' and damage['offset'] == start
    assert doc['integrity']['chunks_read'] == len(offsets) - 1  # the index reads on past it
    assert_numbers_from_intact(doc, intact_doc)
    # without a summary the file cannot be read past the bad length: the rest is missing
    unindexed = tmp_path / 'length_cut.mcap'
    unindexed.write_bytes(bytes(data[:offsets[-1][0] + offsets[-1][1]]))
    doc, _err = analyze_main(unindexed, expect=1)
    assert doc['integrity']['chunks_read'] == len(offsets) // 2
    assert doc['integrity']['damage'][0]['offset'] == start
    assert doc['last_stamp_s'] < offsets[len(offsets) // 2][2] * 1e-9 - 1_700_000_000 + 0.1
    assert_numbers_from_intact(doc, intact_doc)


def _split(path, out_dir, parts):
    """Copy the bag into ``parts`` files of consecutive chunks and a rosbag2 metadata.yaml."""
    out_dir.mkdir()
    stream = BagStream(path)
    chunks = list(stream)
    bounds = np.array_split(np.arange(len(chunks)), parts)
    names = []
    for i, idx in enumerate(bounds):
        name = f'{out_dir.name}_{i}.mcap'
        names.append(name)
        writer = BagWriter(out_dir / name)
        for channel in stream.channels.values():
            schema = stream.schemas[channel.schema_id]
            writer.add_channel(channel.topic, schema.name, schema.encoding, schema.data,
                               channel.metadata)
        for k in idx:
            for channel_id, seq, log_ns, pub_ns, data in chunks[k]:
                writer.write(stream.channels[channel_id].topic, data, log_ns, pub_ns, seq)
        writer.close()
    files = ''.join(f'    - {n}\n' for n in names)
    (out_dir / 'metadata.yaml').write_text(
        'rosbag2_bagfile_information:\n  version: 9\n  storage_identifier: mcap\n'
        f'  relative_file_paths:\n{files}  compression_format: ""\n  compression_mode: ""\n')
    return names


def test_split_directory_of_12_files_reads_in_metadata_order(tmp_path, intact):
    path, intact_doc = intact
    names = _split(path, tmp_path / 'split', 12)
    assert [p.name for p in sorted((tmp_path / 'split').glob('*.mcap'))][:3] == \
        ['split_0.mcap', 'split_1.mcap', 'split_10.mcap']  # name order would be wrong
    assert [p.name for p in bag_files(tmp_path / 'split')] == names
    doc, _err = analyze_main(tmp_path / 'split')
    assert doc['problems'] == [] and doc['samples'] == intact_doc['samples']
    assert_numbers_from_intact(doc, intact_doc)
    assert doc['segments'] == intact_doc['segments']
    # without metadata.yaml (a killed recorder): by split number, not by name
    (tmp_path / 'split' / 'metadata.yaml').unlink()
    assert [p.name for p in bag_files(tmp_path / 'split')] == names


def test_rosbags_convert_to_sqlite3_and_back(tmp_path, intact):
    path, intact_doc = intact
    sqlite, back, packed = tmp_path / 'sqlite', tmp_path / 'back', tmp_path / 'packed'
    for args in (['--src', path, '--dst', sqlite, '--dst-storage', 'sqlite3'],
                 ['--src', sqlite, '--dst', back, '--dst-storage', 'mcap'],
                 ['--src', path, '--dst', packed, '--dst-storage', 'mcap', '--compress',
                  'zstd', '--compress-mode', 'file']):
        proc = subprocess.run([str(CONVERT)] + [str(a) for a in args], capture_output=True,
                              timeout=120)
        assert proc.returncode == 0, proc.stderr.decode()[-2000:]
    _doc, err = analyze_main(sqlite, expect=2)
    assert 'rosbag2 sqlite3 bag' in err and 'rosbags-convert --src' in err
    _doc, err = analyze_main(packed, expect=2)
    assert 'file-compressed' in err and 'rosbags-convert --src' in err
    assert [m.get('') for m in read_metadata(bag_files(back)[0])] in ([], ['rosbag2'])
    doc, _err = analyze_main(back)
    assert doc['problems'] == [] and doc['preset'] == 'paper'
    assert doc['segments'] == intact_doc['segments']
    for key in RESULT_KEYS:
        _close(doc[key], intact_doc[key], key)


def test_bag_like_ros2_bag_record_of_the_physical_preset(tmp_path):
    """No MCAP metadata but rosbag2's; the recorder joined late (configs after 5 samples)."""
    values = load_preset('physical')
    model = build_model(values['joint_sim'])
    profile = build_profile(values['ebac_controller'])
    run = sampled_run(model, build_controller(values['ebac_controller']), 1.0, 1e-3,
                      steps=[(profile.step_time_s, profile.final)],
                      substeps=int(values['joint_sim']['substeps']))
    bag = write_run(tmp_path / 'recorded.mcap', run, values, model, config_after=5)
    assert [m[''] for m in read_metadata(bag)] == ['rosbag2']
    doc, _err = analyze_main(bag)
    assert doc['problems'] == [] and doc['preset'] == 'physical'
    assert doc['segments'][0]['controller']['k_pf'] == values['ebac_controller']['k_pf']
    reference = reproduce('physical', 'sampled')
    for key in RESULT_KEYS:
        _close(doc[key], bag_dict_value(reference, key), key)
    assert doc['dominant_t0']['poles'][0] == pytest.approx([-0.5776, 20.9168], abs=1e-4)


def bag_dict_value(result, key):
    from dataclasses import asdict
    value = asdict(result)[key]
    return value


def test_gain_change_mid_step(tmp_path):
    """k_pf 70 -> 90 accepted at 0.2 s, while the step of t = 0 is still rising."""
    changed = EBAC.with_changes(k_pf=90.0)
    run = sampled_run(MODEL, EBAC, 1.5, 1e-3, params_changes=[(0.2, changed)])
    bag = write_run(tmp_path / 'change.mcap', run,
                    events=[(0.2, 'ebac_controller', {'k_pf': 90.0})])
    doc, _err = analyze_main(bag, expect=1)
    step, change = doc['segments']
    assert (step['kind'], step['end'], change['kind'], change['end']) == \
        ('step', 'change', 'change', 'end')
    # the step had not settled when its gains changed: none of its step metrics exists
    assert all(step[k] is None for k in STEP_METRICS)
    assert any('segment 0' in p and 'not in the band' in p for p in doc['problems'])
    assert step['poles_t05'] == [] and step['pole_times_after_step_s'] == [0.0, None]
    assert change['rise_time_s'] is None and change['overshoot_pct'] is None
    assert change['final_value'] == pytest.approx(float(run.y[-1]), rel=1e-12)
    assert [s['controller']['k_pf'] for s in doc['segments']] == [70.0, 90.0]
    for seg, k in ((step, 0), (change, 200), (change, 700)):
        key = 'poles_t0' if k in (0, 200) else 'poles_t05'
        report = analyze_poles(MODEL, float(run.k_p[k]), float(run.k_v[k]), float(run.x[k, 2]))
        _close(seg[key], [[p.real, p.imag] for p in report.poles], key)
    assert doc['config_changes'][0]['sample_time_s'] == pytest.approx(0.2, abs=1e-12)
    assert doc['change_comparisons'][0]['time_s'] == pytest.approx(0.2)
    # the figure's marker is on the sample-time axis
    from ebac_ros.tools.analysis.output import figure_markers
    assert [round(t, 9) for t, _label in figure_markers(analyze_bag(bag))] == [0.2]


def test_directory_bag_of_a_killed_recorder_recovers_to_a_valid_directory(tmp_path, run):
    writer = RunBagWriter(tmp_path / 'killed', MODEL, 0.01, chunk_size_bytes=16384,
                          write_metadata_yaml=True)
    writer.configure({n: VALUES[n] for n in CONFIG_NODES})
    writer.write_run(run)
    writer.close()
    directory = tmp_path / 'killed'
    mcap = directory / 'killed_0.mcap'
    mcap.write_bytes(mcap.read_bytes()[:mcap.stat().st_size // 2])
    (directory / 'metadata.yaml').unlink()  # a killed recorder writes none
    assert recover_main([str(directory)]) == 0
    out = tmp_path / 'killed_recovered'
    assert (out / 'metadata.yaml').is_file()
    with AnyReader([out]) as reader:  # rosbags reads the directory by its metadata.yaml
        count = sum(1 for _ in reader.messages())
    cut = analyze_bag(directory)
    recovered = analyze_bag(out)
    assert 0 < count == sum(message_counts(bag_files(out)[0]).values())
    assert recovered.samples == cut.samples and recovered.complete and not cut.complete
    for a, b in zip(bag_dict(recovered)['segments'], bag_dict(cut)['segments']):
        for key in ('step_time_s', 'poles_t0'):
            assert a[key] == b[key]
    assert not math.isnan(cut.last_stamp_s)
    shutil.rmtree(out)
