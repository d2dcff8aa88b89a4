"""
``ebac_analyze``: step metrics, dynamic poles and parameter changes of recorded bags.

Each bag (an MCAP file, or a rosbag2 folder of them) is streamed once with bounded memory and
every chunk is checked. Per segment (a step of the reference or an accepted gain change): the
step metrics of the controller state's y, and the poles recomputed at its start and 0.5 s after
from the recorded x3 and gains and the config topics' model; the monitor's pole messages are
checked against :func:`ebac_ros.core.analyze_poles`; Figs. 10-13 from the recorded
trajectories. A number the bag cannot give is null. Several bags are compared side by side.

Exit status: 0 every bag complete and analysed without problems; 1 analysed, with problems
listed (damaged or cut-off bag, missing config topics, metrics absent, ...); 2 a bag unreadable
(missing, not MCAP, sqlite3 or file-compressed rosbag2). Examples: docs/analyze.md.
"""

import argparse
from pathlib import Path
import re
import sys
from typing import List, Optional, Sequence

from ebac_ros.core.errors import EbacError
from ebac_ros.tools.analysis.analyzer import DEFAULT_POLE_CHECK_MAX
from ebac_ros.tools.analysis.config import MODEL_NODE


#: Keys of the --json object of one bag (tested against bag_dict and docs/analyze.md).
JSON_KEYS = ('mode', 'preset', 'rise_time_s', 'settling_time_s', 'overshoot_pct',
             'final_output', 'poles_t0', 'poles_t05', 'dominant_t0', 'dominant_t05',
             'margin_t0_rad_s', 'margin_t05_rad_s', 'source', 'bag', 'label', 'size_bytes',
             'complete', 'integrity', 'messages', 'samples', 'first_stamp_s', 'last_stamp_s',
             'runs', 'coverage', 'segments', 'pole_check', 'config', 'config_changes',
             'change_comparisons', 'monitor_summary', 'options', 'problems', 'elapsed_s',
             'messages_read')
#: Keys several bags add, and the keys report.json adds.
SEVERAL_KEYS = ('bags', 'comparison')
REPORT_KEYS = ('figures', 'trajectories', 'problem_list')
_SPLIT = re.compile(r'^(.*)_(\d+)\.mcap$')


def expand_bags(bags: Sequence[Path]) -> List[Path]:
    """
    Return the bags named: a folder without metadata.yaml holds several bags unless it is one.

    A folder without ``metadata.yaml`` is one bag (a killed recorder's) only when its files
    are the splits ``<name>_<n>.mcap`` of one name; otherwise each file is a bag of its own.
    """
    out: List[Path] = []
    for bag in bags:
        if bag.is_dir() and not (bag / 'metadata.yaml').is_file():
            files = sorted(bag.glob('*.mcap'))
            prefixes = {m.group(1) if m else None
                        for m in (_SPLIT.match(f.name) for f in files)}
            if len(files) > 1 and (None in prefixes or len(prefixes) > 1):
                out.extend(files)
                continue
        out.append(bag)
    return out


def default_out_dir(bags: Sequence[Path]) -> Path:
    """Return ``<stem>_analysis`` (one bag) or ``<stem>_vs_<stem>..._analysis`` (several)."""
    stems = [b.stem if b.suffix == '.mcap' else b.name for b in bags]
    if len(stems) == 1:
        name = stems[0]
    elif len(stems) == 2:
        name = f'{stems[0]}_vs_{stems[1]}'
    else:
        name = f'{stems[0]}_and_{len(stems) - 1}_more'
    return bags[0].resolve().parent / f'{name}_analysis'


def _labels(bags: Sequence[Path]) -> List[str]:
    labels = [b.stem if b.suffix == '.mcap' else b.name for b in bags]
    seen: dict = {}
    out = []
    for label in labels:
        seen[label] = seen.get(label, 0) + 1
        out.append(label if seen[label] == 1 else f'{label}_{seen[label]}')
    return out


def arms_in(bag: Path) -> List[str]:
    """
    Return the namespaces of the arms a bag holds, by their controllers' state topics.

    ``'/arm1/ebac_controller/state'`` is the arm ``/arm1``, ``'/ebac_controller/state'`` the
    root (``''``); a bag with none gives ``['']``.
    """
    from ebac_ros.bag.files import bag_files
    from ebac_ros.bag.raw import topic_types
    from ebac_ros.wire.topics import CONTROLLER_STATE
    found = set()
    for file in bag_files(bag):
        found |= {topic[:-len(CONTROLLER_STATE)] for topic in topic_types(file)
                  if topic.endswith(CONTROLLER_STATE)}
    return sorted(found) or ['']


def model_node_in(bag: Path, namespace: str = '') -> Optional[str]:
    """
    Return the model node the bag's controller used (its config record's ``model_node``).

    None when the bag has no readable controller config record, or it names none.
    """
    from ebac_ros.bag.files import bag_files
    from ebac_ros.bag.raw import iter_raw
    from ebac_ros.tools.analysis.config import model_node_name
    from ebac_ros.wire.cdr import unpack_string
    from ebac_ros.wire.config import parse_config
    topic = f'{namespace.rstrip("/")}/ebac_controller/config'
    for file in bag_files(bag):
        try:
            for _topic, _log_ns, data in iter_raw(file, [topic]):
                value = parse_config(unpack_string(data)).parameters.get('model_node')
                return model_node_name(str(value)) if value else None
        except (ValueError, OSError, EbacError):
            return None
    return None


def _arm_label(label: str, namespace: str) -> str:
    """Return a bag's label for one of its arms, fit for file names: 'arms_arm1'."""
    return '_'.join([label] + [part for part in namespace.split('/') if part]) \
        if namespace.strip('/') else f'{label}_root'


def build_parser() -> argparse.ArgumentParser:
    """Return the command-line parser."""
    parser = argparse.ArgumentParser(
        prog='ebac_analyze', description=__doc__.strip().splitlines()[0],
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog='The --json object of a bag has the keys ' + ', '.join(JSON_KEYS)
               + " (the first 12 are ebac_reproduce --json's, for the first step); several "
               'bags add ' + ', '.join(SEVERAL_KEYS) + '; report.json adds '
               + ', '.join(REPORT_KEYS) + '. stdout: the results; stderr: progress.')
    parser.add_argument('bags', nargs='+', type=Path, metavar='BAG',
                        help='MCAP file or rosbag2 folder')
    parser.add_argument('--json', action='store_true',
                        help='print one JSON object on stdout')
    parser.add_argument('--out', type=Path, default=None,
                        help='folder for report.md, report.json and figures '
                             '(default <bag stem>_analysis next to the bag)')
    parser.add_argument('--preset', default=None,
                        help='preset for nodes whose config topic the bag lacks (an explicit '
                             'choice, labelled "preset (user choice)"; default: none)')
    parser.add_argument('--model-node', default='auto', metavar='NODE',
                        help='the node whose ~/config record is the model: auto (default: '
                             "the model_node of the bag's controller config record, else "
                             'joint_sim), joint_sim, mujoco_joint, dpm_monitor (its own plant.* '
                             'copy) or its topic, e.g. /dpm_monitor/config')
    parser.add_argument('--namespace', default='', metavar='NS',
                        help='the arm to analyze in a bag of several (e.g. /arm1: its '
                             '/arm1/joint_states, /arm1/ebac_controller/state, ...; default '
                             'the root namespace), or all: one report per arm the bag holds')
    parser.add_argument('--band', type=float, default=0.02, help='settling band (0.02 = 2 %%)')
    parser.add_argument('--max-segment-s', type=float, default=10.0,
                        help='longest segment analyzed (s after its start)')
    parser.add_argument('--min-hold-s', type=float, default=0.1,
                        help="data that must follow the settling time for a step's metrics "
                             'to be given (s)')
    parser.add_argument('--pole-check-max', type=int, default=DEFAULT_POLE_CHECK_MAX,
                        help='recompute at most this many monitor messages, spread evenly over '
                             'the bag (0: every one; default %(default)s)')
    parser.add_argument('--no-figures', action='store_true', help='write no PNG figures')
    parser.add_argument('--no-report', action='store_true',
                        help='write neither report files nor figures (with --json)')
    parser.add_argument('--quiet', action='store_true', help='no progress lines on stderr')
    return parser


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Entry point of ``ebac_analyze``."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if not 0 < args.band < 1:
        parser.error(f'--band must be a fraction of the step in (0, 1) (0.02: 2 %), '
                     f'not {args.band:g}')
    if not args.min_hold_s >= 0:
        parser.error('--min-hold-s must be >= 0')
    if not args.max_segment_s > 0:
        parser.error('--max-segment-s must be > 0')
    if args.pole_check_max < 0:
        parser.error('--pole-check-max must be >= 0 (0: every message)')
    if args.out is not None and args.out.exists() and not args.out.is_dir():
        parser.error(f'--out {args.out} is a file, not a folder')
    from ebac_ros.tools.analysis.config import model_node_name
    try:
        model_node = None if args.model_node == 'auto' else model_node_name(args.model_node)
    except ValueError as err:
        parser.error(str(err))
    args.bags = expand_bags(args.bags)
    from ebac_ros.tools.analysis import output
    from ebac_ros.tools.analysis.analyzer import AnalysisOptions, analyze_bag

    analyses = []
    try:
        for bag, label in zip(args.bags, _labels(args.bags)):
            namespaces = arms_in(bag) if args.namespace == 'all' else [args.namespace]
            for namespace in namespaces:
                options = AnalysisOptions(
                    preset=args.preset, band=args.band, max_segment_s=args.max_segment_s,
                    min_hold_s=max(0.0, args.min_hold_s),
                    pole_check_max=max(0, args.pole_check_max),
                    progress=None if args.quiet else sys.stderr,
                    label=_arm_label(label, namespace) if len(namespaces) > 1 else label,
                    model_node=(model_node or model_node_in(bag, namespace)
                                or MODEL_NODE),
                    namespace=namespace)
                analyses.append(analyze_bag(bag, options))
    except (EbacError, OSError) as err:
        print(f'ebac_analyze: error: {err}', file=sys.stderr)
        return 2
    doc = output.full_json(analyses)
    if not args.no_report:
        out_dir = args.out or default_out_dir(args.bags)
        figures = {}
        extra = []
        if not args.no_figures:
            for analysis in analyses:
                figures[analysis.label] = output.bag_figures(out_dir, analysis)
            if len(analyses) > 1:
                path = output.comparison_figure(out_dir, analyses)
                extra = [path] if path is not None else []
        md_path, _json_path, doc = output.write_report(out_dir, analyses, figures, extra)
        print(f'ebac_analyze: report in {md_path.parent}/ (report.md, report.json'
              f'{", figures" if figures else ""})', file=sys.stderr)
    if args.json:
        output.dump(doc, sys.stdout)
    else:
        print(_text_summary(doc, analyses))
    return 1 if any(a.problems for a in analyses) else 0


#: Lines of runs and of problems printed per bag, a '... more' line included (the rest is in
#: report.md and report.json): with the first step's table a bag prints at most 40 lines.
MAX_RUN_LINES = 3
MAX_PROBLEM_LINES = 5


def _text_summary(doc: dict, analyses: list) -> str:
    from ebac_ros.tools.analysis import output
    from ebac_ros.tools.analysis.reference import reference_table
    from ebac_ros.tools.report import format_table

    lines = []
    for bag_doc, analysis in zip(doc.get('bags', [doc]), analyses):
        lines.append(f'bag {bag_doc["label"]}: {bag_doc["samples"]} samples, '
                     f'{len(bag_doc["runs"])} run(s), '
                     f'{len(bag_doc["segments"])} segment(s), '
                     f'{len(bag_doc["config_changes"])} configuration change(s), '
                     f'{len(bag_doc["problems"])} problem(s)'
                     + ('' if bag_doc['complete'] else '; the bag is damaged or incomplete'))
        if analysis.result is not None and analysis.preset_label == 'paper':
            lines.append(format_table(analysis.result, 'first step (ebac_reproduce keys)'))
        elif analysis.references:
            # not the paper's configuration: judged by its own sampled simulation
            ref = analysis.references[0]
            lines.append(reference_table(ref, f'first step of run {ref.run} against the '
                                              'sampled simulation of its configuration'))
        pc = bag_doc['pole_check']
        diff = pc['max_relative_difference']
        lines.append(f'pole check: {pc["checked"]} monitor messages recomputed, max relative '
                     f'difference {"-" if diff is None else format(diff, ".3g")}')
        runs = bag_doc['runs']
        shown = runs if len(runs) <= MAX_RUN_LINES else runs[:MAX_RUN_LINES - 1]
        for run in shown:
            steps = [s for s in bag_doc['segments'] if s['run'] == run['index']
                     and s['kind'] == 'step']
            rises = ', '.join('-' if s['rise_time_s'] is None else f'{s["rise_time_s"]:.4g}'
                              for s in steps[:4]) + (' ...' if len(steps) > 4 else '')
            lines.append(f'run {run["index"]} ({run["reason"]}): {run["samples"]} samples, '
                         f'{run["duration_s"]:.3f} s, {len(steps)} step(s)'
                         + (f', rise (s) {rises}' if steps else ''))
        if len(shown) < len(runs):
            lines.append(f'... {len(runs) - len(shown)} more runs in report.json')
        problems = bag_doc['problems']
        listed = (problems if len(problems) <= MAX_PROBLEM_LINES
                  else problems[:MAX_PROBLEM_LINES - 1])
        lines += [f'problem: {p}' for p in listed]
        if len(listed) < len(problems):
            lines.append(f'... {len(problems) - len(listed)} more problem lines in report.md '
                         'and report.json')
        lines.append('')
    if 'comparison' in doc:
        lines.append(output.comparison_markdown(doc['comparison']))
    return '\n'.join(lines)


if __name__ == '__main__':
    sys.exit(main())
