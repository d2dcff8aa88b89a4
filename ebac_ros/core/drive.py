"""
The drive in the forward path: an LTI compensator G_c given by zeros, poles and gain.

In the paper's case study (Section 4.2, Fig. 9) the compensator adds zeros at -102 +/- j1.18 and
cancels the slow plant pair; docs/model.md fixes it as G_c = 10 Nz F12 / F12s, which has two more
zeros than poles. A digital controller cannot run it, so it belongs to the simulated joint's
drive, realized as G_c / (tau_c s + 1)^m with m = (#zeros - #poles) filter poles at -1/tau_c.
"""

from dataclasses import dataclass, field
from typing import List, Sequence, Tuple

from ebac_ros.core.errors import EbacValueError, require_finite, require_positive
import numpy as np
from numpy.typing import NDArray
import scipy.linalg

FloatArray = NDArray[np.float64]
ComplexArray = NDArray[np.complex128]
StateSpace = Tuple[FloatArray, FloatArray, FloatArray, float]


def _roots_array(name: str, re: Sequence[float], im: Sequence[float]) -> ComplexArray:
    if len(re) != len(im):
        raise EbacValueError(name, f'{len(re)} real parts but {len(im)} imaginary parts')
    roots = np.array([complex(require_finite(f'{name}_re', a), require_finite(f'{name}_im', b))
                      for a, b in zip(re, im)], dtype=complex)
    # A real LTI system needs conjugate roots in pairs.
    if not np.allclose(np.sort_complex(roots), np.sort_complex(np.conj(roots)), rtol=0, atol=1e-9):
        raise EbacValueError(name, 'complex roots must come in conjugate pairs')
    return roots


def _real_poly(roots: ComplexArray) -> FloatArray:
    return np.asarray(np.real(np.poly(roots)) if len(roots) else np.array([1.0]), dtype=float)


def _group(roots: ComplexArray) -> List[ComplexArray]:
    """Split roots into conjugate pairs and pairs of reals (and one single real)."""
    complex_roots = sorted([z for z in roots if z.imag > 1e-12], key=abs)
    reals = sorted([z for z in roots if abs(z.imag) <= 1e-12], key=abs)
    groups = [np.array([z, np.conj(z)]) for z in complex_roots]
    groups += [np.array(reals[i:i + 2]) for i in range(0, len(reals), 2)]
    return groups


def _series(first: StateSpace, second: StateSpace) -> StateSpace:
    a1, b1, c1, d1 = first
    a2, b2, c2, d2 = second
    n1, n2 = a1.shape[0], a2.shape[0]
    a = np.zeros((n1 + n2, n1 + n2))
    a[:n1, :n1] = a1
    a[n1:, :n1] = np.outer(b2, c1)
    a[n1:, n1:] = a2
    b = np.concatenate([b1, b2 * d1])
    c = np.concatenate([d2 * c1, c2])
    return a, b, c, d2 * d1


def _section(num: FloatArray, den: FloatArray) -> StateSpace:
    import scipy.signal    # here: it takes most of a second to import; the presets never need it
    a, b, c, d = scipy.signal.tf2ss(num, den)
    return (np.atleast_2d(a).astype(float), np.ravel(b).astype(float),
            np.ravel(c).astype(float), float(np.ravel(d)[0]) if np.size(d) else 0.0)


@dataclass(frozen=True)
class Drive:
    """
    An LTI drive G(s) = gain * prod(s - z_i) / prod(s - p_j), with filter poles if improper.

    Parameters
    ----------
    zeros, poles
        Complex arrays (conjugate pairs).
    gain
        High-frequency-monic gain (the leading coefficient ratio), finite and non-zero.
    filter_tau_s
        Time constant tau_c of the (tau_c s + 1)^m filter that makes an improper G_c realizable;
        required (> 0) when there are more zeros than poles, ignored otherwise.

    """

    zeros: ComplexArray = field(default_factory=lambda: np.zeros(0, dtype=complex))
    poles: ComplexArray = field(default_factory=lambda: np.zeros(0, dtype=complex))
    gain: float = 1.0
    filter_tau_s: float = 0.0

    def __post_init__(self) -> None:
        """Validate the drive."""
        gain = require_finite('drive.gain', self.gain)
        if gain == 0.0:
            raise EbacValueError('drive.gain', 'must not be 0')
        if np.any(np.real(self.poles) >= 0.0):
            raise EbacValueError('drive.poles', 'must lie in the open left half plane')
        if self.n_filter > 0:
            require_positive('drive.filter_tau_s', self.filter_tau_s)
        elif self.filter_tau_s < 0.0:
            raise EbacValueError('drive.filter_tau_s', 'must be >= 0')

    @classmethod
    def from_parts(cls, zeros_re: Sequence[float], zeros_im: Sequence[float],
                   poles_re: Sequence[float], poles_im: Sequence[float], gain: float,
                   filter_tau_s: float = 0.0) -> 'Drive':
        """Build a drive from real and imaginary parts (as ROS parameters carry them)."""
        return cls(zeros=_roots_array('drive.zeros', zeros_re, zeros_im),
                   poles=_roots_array('drive.poles', poles_re, poles_im),
                   gain=gain, filter_tau_s=filter_tau_s)

    @property
    def n_filter(self) -> int:
        """Return the number m of filter poles that make the drive proper."""
        return max(len(self.zeros) - len(self.poles), 0)

    def numerator(self) -> FloatArray:
        """Return the numerator gain * prod(s - z) of the ideal G_c."""
        return self.gain * _real_poly(self.zeros)

    def denominator(self) -> FloatArray:
        """Return the denominator prod(s - p) of the ideal G_c."""
        return _real_poly(self.poles)

    def realization(self) -> StateSpace:
        """
        Return (A, B, C, D) of the realizable drive G_c / (tau_c s + 1)^m.

        Notes
        -----
        Built as a series of first- and second-order sections, each zero group paired with the
        nearest pole group, then balanced; a single companion form would carry coefficients up
        to 1/tau_c^4 and lose the slow dynamics to rounding.

        """
        filter_poles = np.full(self.n_filter, -1.0 / self.filter_tau_s if self.n_filter else 0.0,
                               dtype=complex)
        pole_groups = _group(np.concatenate([self.poles, filter_poles]))
        zero_groups = _group(self.zeros)
        # Each filter factor 1/(tau s + 1) = (1/tau) / (s + 1/tau) adds gain 1/tau.
        total_gain = self.gain * (1.0 / self.filter_tau_s) ** self.n_filter if self.n_filter \
            else self.gain
        sections: List[StateSpace] = []
        free_poles = list(range(len(pole_groups)))
        for zg in sorted(zero_groups, key=lambda g: -len(g)):
            best = min((i for i in free_poles if len(pole_groups[i]) >= len(zg)),
                       key=lambda i: abs(np.log(abs(np.prod(pole_groups[i])) + 1e-300)
                                         - np.log(abs(np.prod(zg)) + 1e-300)),
                       default=None)
            if best is None:
                raise EbacValueError('drive.zeros', 'cannot pair the zeros with poles')
            free_poles.remove(best)
            sections.append(_section(_real_poly(zg), _real_poly(pole_groups[best])))
        for i in free_poles:
            sections.append(_section(np.array([1.0]), _real_poly(pole_groups[i])))
        if not sections:
            return np.zeros((0, 0)), np.zeros(0), np.zeros(0), float(total_gain)
        system = sections[0]
        for nxt in sections[1:]:
            system = _series(system, nxt)
        a, b, c, d = system
        # Diagonal similarity scaling: it changes no eigenvalue and evens out magnitudes.
        _, (scale, _) = scipy.linalg.matrix_balance(a, permute=False, separate=True)
        a = a * scale[None, :] / scale[:, None]
        b = b / scale
        c = c * scale
        return a, b * total_gain, c, d * total_gain
