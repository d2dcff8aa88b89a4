"""
The built-in step in the run's own time, restarted bumplessly after a pause or a reset.

The reference r of eqs. (6)-(11) is a step (:class:`ebac_ros.core.StepProfile`) placed in the
run it serves, not at an absolute stamp (a real-time plant stamps with the wall clock): its time
counts from the run's origin, the stamp of its first sample. A new origin comes with a reset
(the stamps go back, or the plant says so): r steps from ``step_initial`` at ``step_time_s`` as
in the first run; and with a resume after the samples stopped: the profile restarts from the
current output, r = K_p(0) x3 at the first sample after the pause, so e = 0 there (eqs. 6, 7)
and the law resumes on a zero error instead of a step from wherever the joint drifted to; the
step to ``step_final`` follows ``step_time_s`` later.
"""

from dataclasses import dataclass
from typing import Optional

from ebac_ros.core.simulate import StepProfile


@dataclass
class RunReference:
    """
    The step profile placed in the current run (a small state machine, no ROS).

    Parameters
    ----------
    profile
        The step, in seconds from the run's origin.
    stamps_are_run_time
        The stamps count from the run's start already (simulated time: a lockstep joint
        stamps sample k with k * period_s), so the origin is 0 and only a reset moves it.

    """

    profile: StepProfile
    stamps_are_run_time: bool = False
    origin_ns: Optional[int] = None
    last_ns: Optional[int] = None
    #: ``'reset'`` or ``'resume'`` while a restart waits for its first sample.
    pending: Optional[str] = None
    #: The run's start level after a resume (replaces ``profile.initial``), else None.
    resumed_at: Optional[float] = None

    def reset(self) -> None:
        """Start a new run at the next sample, from ``step_initial`` (the plant was reset)."""
        self.pending = 'reset'

    def resume(self) -> None:
        """Start a new run at the next sample, from that sample's output (after a pause)."""
        self.pending = 'resume'

    def set_profile(self, profile: StepProfile) -> None:
        """Use a new step (a parameter change) in the current run, keeping its origin."""
        self.profile = profile

    def value(self, stamp_ns: int, x3: float = 0.0, k_p_zero: float = 0.0) -> float:
        """
        Return r for the sample at ``stamp_ns``.

        ``x3`` and ``k_p_zero`` (K_p(0)) of this sample give the start level of a resume.
        """
        went_back = self.last_ns is not None and stamp_ns < self.last_ns
        if self.pending is not None or self.origin_ns is None or went_back:
            if self.pending == 'resume' and not went_back:
                self.origin_ns = int(stamp_ns)
                self.resumed_at = k_p_zero * x3
            else:
                self.origin_ns = 0 if self.stamps_are_run_time else int(stamp_ns)
                self.resumed_at = None
            self.pending = None
        self.last_ns = int(stamp_ns)
        t_s = (stamp_ns - self.origin_ns) * 1e-9
        if self.resumed_at is not None and t_s < self.profile.step_time_s - 1e-12:
            return self.resumed_at
        return self.profile.value(t_s)
