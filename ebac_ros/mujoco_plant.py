"""
A joint simulated by MuJoCo from an MJCF file: the package's second, independent plant.

No ROS import and no import of :mod:`ebac_ros.core` (whose plant this one checks): the
dynamics are MuJoCo's, from the MJCF alone. :class:`MujocoJoint` holds a torque over a sample
period (zero-order hold, as ros2_control writes a command once per cycle) and steps MuJoCo's own
integrator ``period_s / timestep`` times. :func:`describe_flexible_joint` reads eq. (12)'s
constants back out of a model built like ``config/mujoco/flexible_joint.xml`` (a rotor body on
a hinge, the link a child body on a second hinge about the same axis whose stiffness is the
spring), so the MJCF can publish its own model record (``plant.*``, ``drive.*``) like joint_sim.
"""

from dataclasses import dataclass
import math
from pathlib import Path
from typing import Dict, List, Optional, Sequence

from ebac_ros.paths import config_dir
import mujoco
import numpy as np

#: The MJCF of the physical preset, shipped in config/mujoco (source tree or share/ebac_ros).
DEFAULT_MJCF = 'flexible_joint.xml'
#: Two values agree when their relative difference is below this (MJCF text -> double -> sums).
_REL_TOL = 1e-9
#: Significant digits of a described constant (the MJCF's own digits survive the round trip).
_DIGITS = 12


class MujocoModelError(ValueError):
    """The MJCF cannot be loaded, or does not have the structure asked of it."""


def default_mjcf_path() -> Path:
    """Return the shipped MJCF: the source tree's config/mujoco or the installed share folder."""
    return config_dir() / 'mujoco' / DEFAULT_MJCF


def _round(value: float) -> float:
    return float(f'{value:.{_DIGITS}g}')


@dataclass(frozen=True)
class HingeChain:
    """Where a hinge is: its dof, and the hinges of the chain whose angles add up to its own."""

    name: str
    dof: int
    chain_qpos: Sequence[int]
    chain_dofs: Sequence[int]


class MujocoJoint:
    """
    An MJCF model stepped by MuJoCo with torques held over each sample.

    Parameters
    ----------
    path
        The MJCF file.
    period_s
        Sample period; a whole number of the MJCF's ``timestep``.
    actuated
        Hinge joints the torques act on (generalized force on their dof), in command order.
    world_angles
        Report each hinge's angle about its axis from the world (the sum of the angles of the
        parallel hinges from the root to it: theta_L for the link of a flexible joint, as an
        encoder on the link reads it) instead of MuJoCo's angle relative to the parent body.

    """

    def __init__(self, path: str, period_s: float, actuated: Sequence[str],
                 world_angles: bool = True) -> None:
        try:
            self.model = mujoco.MjModel.from_xml_path(str(path))
        except (ValueError, OSError) as err:
            raise MujocoModelError(f'mjcf {path}: {err}') from err
        self.path = str(path)
        self.data = mujoco.MjData(self.model)
        timestep = float(self.model.opt.timestep)
        ratio = period_s / timestep
        self.substeps = int(round(ratio))
        if self.substeps < 1 or abs(ratio - self.substeps) > 1e-6 * ratio:
            raise MujocoModelError(f'period_s {period_s:g} is not a whole number of the MJCF '
                                   f'timestep {timestep:g}')
        self.period_s = float(period_s)
        self.hinges = self._hinges(world_angles)
        self.names = [h.name for h in self.hinges]
        by_name = {h.name: h for h in self.hinges}
        missing = [name for name in actuated if name not in by_name]
        if missing:
            raise MujocoModelError(f'mjcf {path}: no hinge joint {missing} (has {self.names})')
        self._actuated_dofs = np.array([by_name[n].dof for n in actuated], dtype=int)
        self.step_index = 0
        self.torque = np.zeros(len(actuated))
        mujoco.mj_forward(self.model, self.data)

    def _hinges(self, world_angles: bool) -> List[HingeChain]:
        m = self.model
        mujoco.mj_forward(m, self.data)
        out = []
        for j in range(m.njnt):
            if m.jnt_type[j] != mujoco.mjtJoint.mjJNT_HINGE:
                continue
            name = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, j)
            chain = [j]
            if world_angles:
                axis = self.data.xaxis[j]
                body = int(m.body_parentid[m.jnt_bodyid[j]])
                while body > 0:
                    for k in range(m.body_jntadr[body], m.body_jntadr[body] + m.body_jntnum[body]):
                        if m.jnt_type[k] != mujoco.mjtJoint.mjJNT_HINGE or \
                                abs(abs(float(self.data.xaxis[k] @ axis)) - 1.0) > _REL_TOL:
                            raise MujocoModelError(
                                f'joint {name}: world_angles needs every joint above it to be '
                                'a hinge parallel to it')
                        chain.append(k)
                    body = int(m.body_parentid[body])
            signs = [float(np.sign(self.data.xaxis[k] @ self.data.xaxis[j])) for k in chain]
            if any(s < 0 for s in signs):
                raise MujocoModelError(f'joint {name}: a hinge above it turns the other way')
            out.append(HingeChain(name, int(m.jnt_dofadr[j]),
                                  [int(m.jnt_qposadr[k]) for k in chain],
                                  [int(m.jnt_dofadr[k]) for k in chain]))
        return out

    @property
    def t_s(self) -> float:
        """Time of the current sample."""
        return self.step_index * self.period_s

    def positions(self) -> List[float]:
        """Return each hinge's angle (rad), in :attr:`names` order."""
        q = self.data.qpos
        return [float(sum(q[i] for i in h.chain_qpos)) for h in self.hinges]

    def velocities(self) -> List[float]:
        """Return each hinge's rate (rad/s), in :attr:`names` order."""
        v = self.data.qvel
        return [float(sum(v[i] for i in h.chain_dofs)) for h in self.hinges]

    def efforts(self) -> List[float]:
        """Return the torque applied on each hinge (N m; 0 where none is)."""
        applied = self.data.qfrc_applied
        return [float(applied[h.dof]) for h in self.hinges]

    def step(self, torque: Sequence[float]) -> None:
        """Advance one sample with ``torque`` (one per actuated joint) held over it."""
        self.torque = np.asarray(torque, dtype=float)
        self.data.qfrc_applied[:] = 0.0
        self.data.qfrc_applied[self._actuated_dofs] = self.torque
        mujoco.mj_step(self.model, self.data, nstep=self.substeps)
        self.step_index += 1

    def reset(self) -> None:
        """Return to the MJCF's initial state (qpos0, at rest) and time 0."""
        mujoco.mj_resetData(self.model, self.data)
        mujoco.mj_forward(self.model, self.data)
        self.step_index = 0


def _axis_inertia(joint: MujocoJoint, bodies: Sequence[int], anchor: np.ndarray,
                  axis: np.ndarray) -> float:
    """Return the inertia of ``bodies`` about the line through ``anchor`` along ``axis``."""
    m, d = joint.model, joint.data
    total = 0.0
    for b in bodies:
        rot = d.ximat[b].reshape(3, 3)
        local = rot.T @ axis
        total += float(local @ (m.body_inertia[b] * local))
        offset = d.xipos[b] - anchor
        perp = offset - (offset @ axis) * axis
        total += float(m.body_mass[b]) * float(perp @ perp)
    return total


def _subtree(model: mujoco.MjModel, root: int) -> List[int]:
    out = [root]
    for b in range(root + 1, model.nbody):
        if int(model.body_parentid[b]) in out:
            out.append(b)
    return out


def describe_flexible_joint(joint: MujocoJoint, motor: str, link: str) -> Dict[str, object]:
    """
    Return eq. (12)'s constants of a flexible joint in the MJCF, as a model record's keys.

    Parameters
    ----------
    joint
        The loaded MJCF.
    motor, link
        The rotor's hinge and the link's hinge (a child of the rotor body, same axis and
        anchor, its stiffness the spring).

    Returns
    -------
    dict
        ``plant.*`` in the physical form of eq. (12) (``gear_ratio`` -1: the spring acts on
        theta_L - theta_M) when the link is a uniform rod (pivot inertia m l^2 / 3 with its
        centre of mass at l / 2), else the coefficients a1..a7, b of eq. (14) (eq. 15 with
        J_L the pivot inertia and m g c for m g l / 2); ``drive.enabled`` false.

    Raises
    ------
    MujocoModelError
        When the MJCF is not such a joint (the reason names what differs).

    Notes
    -----
    In MuJoCo's coordinates (theta_M, theta_L - theta_M) the kinetic energy of a link on the
    rotor's axis is J_L (theta_L')^2 / 2, so the equations are eq. (12) exactly: J_M is the
    rotor's inertia about the axis plus the motor hinge's armature, B_M its damping, k the
    link hinge's stiffness. The link hinge must have no damping, armature, friction or limit
    (eq. 12 has none on the deflection), and x3 = 0 must hang straight down.

    """
    m, d = joint.model, joint.data
    ids = {}
    for role, name in (('motor', motor), ('link', link)):
        j = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, name)
        if j < 0 or m.jnt_type[j] != mujoco.mjtJoint.mjJNT_HINGE:
            raise MujocoModelError(f'no hinge joint {name!r} for the {role}')
        ids[role] = j
    jm, jl = ids['motor'], ids['link']
    rotor, link_body = int(m.jnt_bodyid[jm]), int(m.jnt_bodyid[jl])
    if int(m.body_parentid[link_body]) != rotor:
        raise MujocoModelError(f'the body of {link} is not a child of the body of {motor}')
    if m.body_jntnum[rotor] != 1 or m.body_jntnum[link_body] != 1 or \
            int(m.body_parentid[rotor]) != 0:
        raise MujocoModelError('the rotor must hang from the world on one hinge and the link '
                               'from the rotor on one hinge')
    axis = np.array(d.xaxis[jm], dtype=float)
    anchor = np.array(d.xanchor[jm], dtype=float)
    if abs(float(axis @ d.xaxis[jl]) - 1.0) > _REL_TOL or \
            np.linalg.norm(d.xanchor[jl] - anchor) > 1e-12:
        raise MujocoModelError(f'{link} must turn about the axis of {motor}, same direction')
    dof_m, dof_l = int(m.jnt_dofadr[jm]), int(m.jnt_dofadr[jl])
    for what, value in (('damping', m.dof_damping[dof_l]), ('armature', m.dof_armature[dof_l]),
                        ('frictionloss', m.dof_frictionloss[dof_l]),
                        ('springref', m.qpos_spring[m.jnt_qposadr[jl]]),
                        ('qpos0', m.qpos0[m.jnt_qposadr[jl]]),
                        ('stiffness of the motor', m.jnt_stiffness[jm]),
                        ('frictionloss of the motor', m.dof_frictionloss[dof_m]),
                        ('qpos0 of the motor', m.qpos0[m.jnt_qposadr[jm]])):
        if float(value) != 0.0:
            raise MujocoModelError(f'{link if "motor" not in what else motor}: {what} '
                                   f'{float(value):g} is not in eq. (12)')
    if m.jnt_limited[jm] or m.jnt_limited[jl]:
        raise MujocoModelError('eq. (12) has no joint limits')
    link_bodies = _subtree(m, link_body)
    rotor_bodies = [b for b in _subtree(m, rotor) if b not in link_bodies]
    j_m = _axis_inertia(joint, rotor_bodies, anchor, axis) + float(m.dof_armature[dof_m])
    j_l = _axis_inertia(joint, link_bodies, anchor, axis)
    mass = float(sum(m.body_mass[b] for b in link_bodies))
    com = sum(float(m.body_mass[b]) * d.xipos[b] for b in link_bodies) / mass
    offset = com - anchor
    perp = offset - (offset @ axis) * axis
    c = float(np.linalg.norm(perp))
    gravity = np.array(m.opt.gravity, dtype=float)
    g = float(np.linalg.norm(gravity))
    rotor_com = sum(float(m.body_mass[b]) * (d.xipos[b] - anchor) for b in rotor_bodies)
    if g > 0.0:
        if abs(float(gravity @ axis)) > _REL_TOL * g:
            raise MujocoModelError('gravity must be across the axis (eq. 12: a vertical arm)')
        if c > 0.0 and float(perp @ gravity) < (1.0 - _REL_TOL) * c * g:
            raise MujocoModelError('at theta_L = 0 the link must hang straight down')
        rotor_perp = rotor_com - (rotor_com @ axis) * axis
        if float(np.linalg.norm(rotor_perp)) > 1e-12:
            raise MujocoModelError("the rotor's centre of mass must be on its axis")
    k = float(m.jnt_stiffness[jl])
    b_m = float(m.dof_damping[dof_m])
    record: Dict[str, object] = {'drive.enabled': False}
    rod_l = 2.0 * c
    if c > 0.0 and abs(j_l - mass * rod_l * rod_l / 3.0) <= _REL_TOL * j_l:
        record.update({'plant.model': 'physical', 'plant.j_m_kgm2': _round(j_m),
                       'plant.b_m_nms': _round(b_m), 'plant.k_nm_rad': _round(k),
                       'plant.gear_ratio': -1.0, 'plant.m_kg': _round(mass),
                       'plant.l_m': _round(rod_l), 'plant.b_l_nms': 0.0,
                       'plant.g_m_s2': _round(g)})
        return record
    record.update({'plant.model': 'coefficients', 'plant.a1': _round(k / j_m),
                   'plant.a2': _round(b_m / j_m), 'plant.a3': _round(-k / j_m),
                   'plant.a4': _round(-k / j_l), 'plant.a5': _round(k / j_l),
                   'plant.a6': _round(mass * g * c / j_l), 'plant.a7': 0.0,
                   'plant.b': _round(1.0 / j_m)})
    return record


def chirp_torque(t_s: np.ndarray, amplitude: float, f0_hz: float, f1_hz: float,
                 duration_s: float) -> np.ndarray:
    """Return a linear chirp from ``f0_hz`` to ``f1_hz`` over ``duration_s`` (the test input)."""
    rate = (f1_hz - f0_hz) / duration_s
    return amplitude * np.sin(2.0 * math.pi * (f0_hz * t_s + 0.5 * rate * t_s * t_s))


def run_torques(joint: MujocoJoint, torques: Sequence[float],
                observed: Optional[Sequence[str]] = None) -> np.ndarray:
    """
    Return the positions and rates of ``observed`` (default all hinges) at each sample.

    Row k is the state at sample k, before ``torques[k]`` is applied (rows: len + 1).
    """
    names = list(observed) if observed is not None else joint.names
    index = [joint.names.index(n) for n in names]
    out = np.empty((len(torques) + 1, 2 * len(names)))
    for k in range(len(torques) + 1):
        pos, vel = joint.positions(), joint.velocities()
        out[k] = [pos[i] for i in index] + [vel[i] for i in index]
        if k < len(torques):
            joint.step([torques[k]])
    return out
