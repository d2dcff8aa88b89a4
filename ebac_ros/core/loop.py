"""
The loop the E-BAC sees: the flexible-joint plant (14) behind an optional drive G_c.

Two forms of the same loop:

* the realizable loop (plant + drive with its filter), which the simulated joint integrates
  exactly between samples and whose frozen-time poles the monitor reports;
* the ideal loop (drive without filter), reduced by the cancelled plant pair, which the reference
  simulation integrates and whose frozen poles are the roots of F12s F34 + 10 Nz (K_v s + K_p)
  for the paper preset (docs/model.md).
"""

from dataclasses import dataclass
from functools import cached_property
from typing import Optional, Tuple

from ebac_ros.core.drive import Drive
from ebac_ros.core.errors import EbacValueError, require_positive
from ebac_ros.core.plant import FlexibleJointPlant
import numpy as np
from numpy.typing import NDArray
import scipy.linalg

FloatArray = NDArray[np.float64]
ComplexArray = NDArray[np.complex128]

#: Relative distance within which a drive zero cancels a plant pole (a hidden mode).
CANCEL_RTOL = 1e-3


@dataclass(frozen=True)
class Discretization:
    """
    Exact zero-order-hold discretization of the realizable loop for one sub-step.

    Attributes
    ----------
    phi, gamma_v, gamma_d
        z[k+1] = phi z[k] + gamma_v v + gamma_d d, d = x3 - sin(x3) held over the sub-step.
    substeps, dt_s
        Sub-steps per sample and the sample period.

    """

    phi: FloatArray
    gamma_v: FloatArray
    gamma_d: FloatArray
    substeps: int
    dt_s: float


def polynomial_roots(coefficients: FloatArray) -> ComplexArray:
    """
    Return the roots of a polynomial (highest power first), exactly as ``np.roots`` does.

    Notes
    -----
    The eigenvalues of the same companion matrix ``np.roots`` builds, so the same floats; only
    its checks are skipped when the leading and the constant coefficient are nonzero (no
    zeros to trim), which would otherwise be a sizeable share of the monitor's pole analysis
    per report (docs/performance.md).

    """
    p = np.asarray(coefficients)
    if p.ndim != 1 or len(p) < 2 or p[0] == 0 or p[-1] == 0 or p.dtype.kind not in 'fc':
        return np.asarray(np.roots(p), dtype=complex)
    n = len(p) - 1
    companion = np.diag(np.ones(n - 1, p.dtype), -1)
    companion[0, :] = -p[1:] / p[0]
    return np.asarray(np.linalg.eigvals(companion), dtype=complex)


@dataclass(frozen=True)
class LoopModel:
    """
    Plant plus optional drive.

    Parameters
    ----------
    plant
        The flexible joint, eq. (14).
    drive
        The forward-path compensator G_c (Fig. 9), or None for a torque command (tau = v).

    """

    plant: FlexibleJointPlant
    drive: Optional[Drive] = None

    # -- realizable loop ---------------------------------------------------------------------
    def n_states(self) -> int:
        """Return the number of states of the realizable loop (4 plant states + the drive's)."""
        return int(self.augmented()[0].shape[0])

    def augmented(self) -> Tuple[FloatArray, FloatArray, FloatArray, FloatArray, float]:
        """
        Return (A, B_v, B_d, C_tau, D_tau) of the realizable loop at psi = 1 (read-only arrays).

        Notes
        -----
        z = (x, x_d); x' = A_p x + b (C_d x_d + D_d v) + E d, x_d' = A_d x_d + B_d v, with the
        exact split of :meth:`FlexibleJointPlant.linear_split`; tau = C_d x_d + D_d v. Built
        once per model: every frozen-pole evaluation needs it, and the drive's sectioned
        realization costs more than the eigenvalues themselves.

        """
        return self._augmented

    @cached_property
    def _augmented(self) -> Tuple[FloatArray, FloatArray, FloatArray, FloatArray, float]:
        a_p, b_p, e_p = self.plant.linear_split()
        if self.drive is None:
            parts = (a_p, b_p, e_p, np.zeros(4))
            d_d = 1.0
        else:
            a_d, b_d, c_d, d_d = self.drive.realization()
            nd = a_d.shape[0]
            a = np.zeros((4 + nd, 4 + nd))
            a[:4, :4] = a_p
            a[:4, 4:] = np.outer(b_p, c_d)
            a[4:, 4:] = a_d
            parts = (a, np.concatenate([b_p * d_d, b_d]), np.concatenate([e_p, np.zeros(nd)]),
                     np.concatenate([np.zeros(4), c_d]))
        for array in parts:
            array.setflags(write=False)  # shared by every caller: nobody may change it
        return parts[0], parts[1], parts[2], parts[3], float(d_d)

    def frozen_matrix(self, psi_value: float) -> FloatArray:
        """Return the realizable loop's open-loop matrix with sin(x3) = psi x3 frozen."""
        a = self.augmented()[0].copy()
        a[3, 2] -= self.plant.a6 * (psi_value - 1.0)
        return a

    def closed_loop_matrix(self, k_p: float, k_v: float, psi_value: float) -> FloatArray:
        """Return A - B_v K with v = r - K_p x3 - K_v x4, all frozen (dynamic pole motion)."""
        a = self.frozen_matrix(psi_value)
        b_v = self.augmented()[1]
        gain_row = np.zeros(a.shape[0])
        gain_row[2], gain_row[3] = k_p, k_v
        return a - np.outer(b_v, gain_row)

    def closed_loop_matrices(self, k_p: FloatArray, k_v: FloatArray,
                             psi_values: FloatArray) -> FloatArray:
        """Return :meth:`closed_loop_matrix` for arrays of operating points, stacked (N, n, n)."""
        k_p, k_v, psi_values = np.broadcast_arrays(np.asarray(k_p, dtype=float),
                                                   np.asarray(k_v, dtype=float),
                                                   np.asarray(psi_values, dtype=float))
        a0, b_v = self.augmented()[0], self.augmented()[1]
        stack = np.repeat(a0[None, :, :], k_p.size, axis=0)
        stack[:, 3, 2] -= self.plant.a6 * (psi_values.ravel() - 1.0)
        stack[:, :, 2] -= b_v[None, :] * k_p.ravel()[:, None]
        stack[:, :, 3] -= b_v[None, :] * k_v.ravel()[:, None]
        return stack

    def discretize(self, dt_s: float, substeps: int = 1) -> Discretization:
        """Return the exact ZOH discretization over dt_s / substeps (matrix exponential)."""
        dt = require_positive('period_s', dt_s)
        if int(substeps) < 1:
            raise EbacValueError('substeps', f'must be >= 1, got {substeps}')
        h = dt / int(substeps)
        a, b_v, b_d, _, _ = self.augmented()
        n = a.shape[0]
        block = np.zeros((n + 2, n + 2))
        block[:n, :n] = a
        block[:n, n] = b_v
        block[:n, n + 1] = b_d
        m = scipy.linalg.expm(block * h)
        return Discretization(phi=m[:n, :n], gamma_v=m[:n, n].copy(),
                              gamma_d=m[:n, n + 1].copy(), substeps=int(substeps), dt_s=dt)

    # -- cancellation -----------------------------------------------------------------------
    def hidden_modes(self, psi_value: float = 1.0) -> ComplexArray:
        """
        Return the plant poles cancelled by drive zeros (neither controllable nor observable).

        Notes
        -----
        The plant's transfer X3/T = -a4 b / det(sI - A) has no finite zeros, so the only
        cancellations in the loop v -> x3 are plant poles that coincide (within
        :data:`CANCEL_RTOL`) with zeros of G_c. Feedback from x3, x4 cannot move them; they are
        not dynamic poles of the loop (docs/model.md).

        """
        if self.drive is None or len(self.drive.zeros) == 0:
            return np.zeros(0, dtype=complex)
        plant_poles = polynomial_roots(self.plant.characteristic_polynomial(psi_value))
        distance = np.abs(self.drive.zeros[None, :] - plant_poles[:, None]).min(axis=1)
        hidden = plant_poles[distance <= CANCEL_RTOL * np.maximum(1.0, np.abs(plant_poles))]
        return np.asarray(hidden, dtype=complex)

    # -- ideal loop -------------------------------------------------------------------------
    def ideal_polynomials(self, psi_value: float = 1.0) -> Tuple[FloatArray, FloatArray]:
        """
        Return (N, D) of the ideal loop v -> x3 with the hidden modes cancelled.

        Notes
        -----
        X3/V = -a4 b G_c / det(sI - A(psi)). For the paper preset N = 10 Nz and
        D = F12s F34, so G(0) = 7.29 (docs/model.md).

        """
        plant_poly = self.plant.characteristic_polynomial(psi_value)
        k = self.plant.torque_to_link_numerator()
        if self.drive is None:
            return np.array([k]), plant_poly
        zeros = list(self.drive.zeros)
        plant_roots = list(np.roots(plant_poly))
        for h in self.hidden_modes(psi_value):
            zeros.pop(int(np.argmin(np.abs(np.array(zeros) - h))))
            plant_roots.pop(int(np.argmin(np.abs(np.array(plant_roots) - h))))
        num = k * self.drive.gain * np.real(np.poly(zeros)) if zeros else \
            np.array([k * self.drive.gain])
        den = np.polymul(np.real(np.poly(self.drive.poles)) if len(self.drive.poles) else [1.0],
                         np.real(np.poly(plant_roots)))
        return np.asarray(num, dtype=float), np.asarray(den, dtype=float)

    def ideal_realization(self) -> Tuple[FloatArray, FloatArray, FloatArray, FloatArray,
                                         FloatArray, FloatArray]:
        """
        Return (A, B_v, B_d, C_x3, C_x4, C_tau_unused) of the ideal loop at psi = 1.

        Notes
        -----
        By superposition x3 = x3_v + x3_d: the v channel is the reduced N/D (controllable
        canonical form, relative degree >= 2 so that x4 = x3_v' = C A w), the residual channel
        d = x3 - sin(x3) drives the plant's own linear part. The result is exact for the
        nonlinear plant with an ideal (unfiltered) compensator.

        """
        num, den = self.ideal_polynomials(1.0)
        if len(den) - len(num) < 2:
            raise EbacValueError('drive', 'the ideal loop v -> x3 needs relative degree >= 2')
        import scipy.signal    # here: the package takes a second to import (see drive.py)
        a_v, b_v, c_v, _ = scipy.signal.tf2ss(num, den)
        a_v = np.atleast_2d(a_v).astype(float)
        b_v = np.ravel(b_v).astype(float)
        c_v = np.ravel(c_v).astype(float)
        c4_v = c_v @ a_v
        a_p, _, e_p = self.plant.linear_split()
        nv = a_v.shape[0]
        a = scipy.linalg.block_diag(a_v, a_p)
        b_vec = np.concatenate([b_v, np.zeros(4)])
        b_d = np.concatenate([np.zeros(nv), e_p])
        c3 = np.concatenate([c_v, [0.0, 0.0, 1.0, 0.0]])
        c4 = np.concatenate([c4_v, [0.0, 0.0, 0.0, 1.0]])
        return a, b_vec, b_d, c3, c4, np.zeros(0)
