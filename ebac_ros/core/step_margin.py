"""
The delay margin of a step: the smallest command delay whose simulated step does not settle.

The frozen delay margin (:func:`ebac_ros.core.sampled.delay_margin`) is a property of one
operating point. A step of the E-BAC loop crosses many: far from the goal K_p(e) is high and
K_v(e) low (eq. (8)), and a large swing can leave the rest point's basin at a delay the rest
point itself tolerates (the physical preset: its step stops settling at 222 samples, while the
frozen margin at its rest point is 244). The step margin answers the question a user asks of a
run, "does this step, with these gains, still settle when each command is d samples late",
by simulating the sampled loop (:func:`ebac_ros.core.simulate_sampled`, the loop the nodes run
with ``command_delay_samples``) and bisecting on d.
"""

import math
from typing import Callable, Optional, Sequence, Union

from ebac_ros.core.ebac import EbacParams
from ebac_ros.core.errors import require_positive
from ebac_ros.core.loop import LoopModel
from ebac_ros.core.sampled import require_delay
from ebac_ros.core.simulate import PiecewiseProfile, simulate_sampled, StepProfile
import numpy as np
from numpy.typing import ArrayLike

#: Windows the end of a run is cut into to tell a decaying swing from a sustained one.
SETTLE_WINDOWS = 5


def settles(y: ArrayLike, reference: float, growth: float = 0.5) -> bool:
    """
    Return whether an output settled: finite, within 10 |r|, its swing decaying at the end.

    The peak-to-peak of the last fifth of the run against the fifth before it: the run settled
    when the last one is below ``growth`` times the one before (0.5 for a step: a sustained or
    growing swing does not settle; 1.0 for a small-signal run, where the growth is linear), or
    negligible (1e-9 |r|).
    """
    values = np.asarray(y, dtype=float)
    if not np.all(np.isfinite(values)) or np.max(np.abs(values)) > 10.0 * abs(reference):
        return False
    size = len(values) // SETTLE_WINDOWS
    last = float(np.ptp(values[-size:]))
    before = float(np.ptp(values[-2 * size:-size]))
    return last <= 1e-9 * abs(reference) or last < growth * before


def first_failing(fails: Callable[[int], bool], stable: int, unstable: int) -> int:
    """Return the smallest d in (stable, unstable] with ``fails(d)``, by bisection."""
    while unstable - stable > 1:
        mid = (stable + unstable) // 2
        stable, unstable = (stable, mid) if fails(mid) else (mid, unstable)
    return unstable


def step_delay_margin(model: LoopModel, params: EbacParams,
                      profile: Union[StepProfile, PiecewiseProfile], period_s: float,
                      substeps: int, duration_s: float, upper: int,
                      x0: Optional[Sequence[float]] = None) -> float:
    """
    Return the smallest command delay (samples) with which the simulated step does not settle.

    Parameters
    ----------
    model, params, profile
        The loop, the controller and its reference, as the nodes run them.
    period_s, substeps, x0
        The sample period, the plant's substeps and initial state (:class:`JointSimulator`).
    duration_s
        The simulated time each delay is judged on (:func:`settles` on its output).
    upper
        A delay known not to settle or the largest searched, e.g. the frozen delay margin at
        the step's rest point (a delay that destabilises the rest point ends every step).

    Returns
    -------
    float
        The margin: 0 when the lockstep step does not settle, inf when ``upper`` still does.

    Notes
    -----
    Bisection assumes that a delay that does not settle is followed by no larger one that does,
    which holds where the loop's swing grows with the delay (checked on both presets by the
    tests' sweep); it costs about log2(upper) simulations.

    """
    require_positive('period_s', period_s)
    require_positive('duration_s', duration_s)
    top = require_delay('upper', upper)
    final = profile.final if isinstance(profile, StepProfile) else profile.value(math.inf)
    reference = final if final else 1.0

    def fails(delay: int) -> bool:
        run = simulate_sampled(model, params, duration_s, period_s, profile, substeps, x0=x0,
                               command_delay_samples=delay)
        return not settles(run.y, reference)

    if fails(0):
        return 0.0
    if top == 0 or not fails(top):
        return math.inf
    return float(first_failing(fails, 0, top))
