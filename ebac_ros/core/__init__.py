"""
The pure numerical core of ebac_ros: numpy and scipy only, no ROS import.

The paper's equations live here and nowhere else; nodes and tools call these functions so a
number means the same thing live and in replay.
"""

from ebac_ros.core.drive import Drive
from ebac_ros.core.ebac import (ControlOutput, EbacParams, evaluate, evaluate_sample,
                                evaluate_sample_or_fixed, link_angle_from_output, solve_error)
from ebac_ros.core.errors import EbacError, EbacValueError, NoRealSolutionError
from ebac_ros.core.gain_laws import GainLaw, kp_law, kv_law
from ebac_ros.core.loop import LoopModel
from ebac_ros.core.metrics import segment_metrics, step_metrics, StepMetrics
from ebac_ros.core.plant import FlexibleJointPlant, psi
from ebac_ros.core.poles import analyze_poles, bandwidth_eq5, DominantPair, PoleReport
from ebac_ros.core.sampled import analyze_sampled, SampledPoleReport
from ebac_ros.core.simulate import (JointSimulator, PiecewiseProfile, Run, simulate_batch,
                                    simulate_reference, simulate_sampled, StepProfile)

__all__ = [
    'ControlOutput', 'DominantPair', 'Drive', 'EbacError', 'EbacParams', 'EbacValueError',
    'FlexibleJointPlant', 'GainLaw', 'JointSimulator', 'LoopModel', 'NoRealSolutionError',
    'PiecewiseProfile', 'PoleReport', 'Run', 'SampledPoleReport', 'StepMetrics', 'StepProfile',
    'analyze_poles', 'analyze_sampled', 'bandwidth_eq5',
    'evaluate', 'evaluate_sample', 'evaluate_sample_or_fixed', 'kp_law', 'kv_law',
    'link_angle_from_output', 'psi',
    'segment_metrics', 'simulate_batch', 'simulate_reference', 'simulate_sampled',
    'solve_error', 'step_metrics',
]
