"""A plant from any URDF arm, simulated by Pinocchio: ``M(q) q̈ + nle(q, q̇) + B q̇ = u``.

So ``f = −M⁻¹ (nle + B q̇)`` and ``g = M⁻¹`` (``nle`` holds the Coriolis, centrifugal and gravity
terms; ``B = diag(damping)`` from each joint's URDF ``<dynamics damping=…>``, applied here
explicitly because Pinocchio's ``aba`` leaves it out).  Only the ``<inertial>`` elements matter:
visual and collision geometry is stripped before parsing (MuJoCo cannot resolve ``package://``
mesh paths).  Joints named in ``lock`` (a gripper's fingers) are turned into fixed joints at
``q = 0``, in the text both engines read, so Pinocchio and MuJoCo see the same arm.

The numeric model is Pinocchio's; the symbolic one (``dynamics(x, ẋ, casadi_ops())``) is a recursive
Newton–Euler in CasADi built from the same parsed joint placements and inertias
(:mod:`lbdnn.plants.rnea_casadi`), tested against Pinocchio: the NMPC's model, and the arm's trace, which
the compiled loop and the compiled controller step run (:meth:`URDFArm._trace`).

Needs the ``robots`` extra: ``pip install 'lbdnn[robots]'`` (Pinocchio, MuJoCo, the URDFs of
``example-robot-data``).
"""
from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np

from ..errors import SettingsError
from .base import Plant
from .compiled_model import CompiledPlant, compile_plant
from .ops import NUMPY

#: Robots of example-robot-data with a preset here: URDF path inside the package's ``robots``
#: folder and the joints locked by default.
ROBOTS = {
    "panda": ("panda_description/urdf/panda.urdf", ("panda_finger_joint1", "panda_finger_joint2")),
    "ur5": ("ur_description/urdf/ur5_robot.urdf", ()),
}


def _require(module: str):
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError:
        raise SettingsError("plant", f"the URDF plants need the `robots` extra ({module} is not installed): "
                            "pip install 'lbdnn[robots]'") from None


def example_robot_data_dir() -> Path:
    """The ``robots`` folder of the installed ``example-robot-data`` (found by its files, not its
    ``load()`` helper, whose package pins an older Pinocchio)."""
    import importlib.metadata as md

    try:
        dist = md.distribution("example-robot-data")
    except md.PackageNotFoundError:
        raise SettingsError("plant", "example-robot-data is not installed: pip install 'lbdnn[robots]'") from None
    path = Path(dist.locate_file("cmeel.prefix/share/example-robot-data/robots"))
    if not path.is_dir():
        raise SettingsError("plant", f"example-robot-data has no robots folder at {path}")
    return path


def robot_urdf(name: str) -> Path:
    """The URDF file of a named robot of example-robot-data (``panda``, ``ur5``)."""
    if name not in ROBOTS:
        raise SettingsError("robot", f"unknown robot {name!r}; known: {sorted(ROBOTS)}")
    return example_robot_data_dir() / ROBOTS[name][0]


def dynamics_urdf(text: str, lock: tuple[str, ...] = ()) -> str:
    """The URDF ``text`` with visual/collision geometry removed and the ``lock`` joints made fixed."""
    text = re.sub(r"<(visual|collision)\b.*?</\1>", "", text, flags=re.S)
    text = re.sub(r"<(visual|collision)\b[^>]*/>", "", text)
    for name in lock:
        pat = re.compile(r'(<joint\b[^>]*\bname="' + re.escape(name) + r'"[^>]*\btype=")[a-z]+(")')
        pat2 = re.compile(r'(<joint\b[^>]*\btype=")[a-z]+("[^>]*\bname="' + re.escape(name) + r'")')
        text, k = pat.subn(r"\1fixed\2", text)
        if k == 0:
            text, k = pat2.subn(r"\1fixed\2", text)
        if k != 1:
            raise SettingsError("lock", f"no joint named {name!r} in the URDF")
    return text


def _check_masses(text: str, urdf) -> None:
    """Refuse a link whose ``<inertial><mass value>`` is not a finite number ≥ 0: urdfdom prints a warning and
    drops an inertial it cannot parse (``"nan"``), and the arm would be built without it.  (A file that is not
    XML is left to the URDF parser, which names it.)"""
    import xml.etree.ElementTree as ET

    try:
        root = ET.fromstring(text)
    except ET.ParseError:
        return
    for link in root.iter("link"):
        mass = link.find("inertial/mass")
        if mass is None:
            continue
        value = mass.get("value")
        try:
            ok = value is not None and float(value) >= 0.0 and math.isfinite(float(value))
        except ValueError:
            ok = False
        if not ok:
            raise SettingsError("urdf", f"{urdf}: link {link.get('name')!r} has mass {value!r}: must be a finite "
                                "number ≥ 0")


class URDFArm(Plant):
    """A fixed-base serial arm from a URDF, ``n = m =`` its number of 1-DOF joints.

    Parameters
    ----------
    urdf : str or Path
        Path of the URDF file.
    lock : sequence of str
        Joints to fix at ``q = 0`` (e.g. a gripper's fingers).
    name : str
        Short identifier for results (default: the file's stem).
    damping : array-like, optional
        Viscous joint damping ``B`` (N·m·s/rad); default: the URDF's ``<dynamics damping>``.
    """

    def __init__(self, urdf, lock=(), name: str | None = None, damping=None):
        pin = _require("pinocchio")
        path = Path(urdf)
        if not path.is_file():
            raise SettingsError("urdf", f"no such file: {urdf}")
        self.urdf_path = str(path)
        if isinstance(lock, str) or not all(isinstance(j, str) for j in lock):
            raise SettingsError("lock", f"must be a list of joint names, got {lock!r}")
        self.lock = tuple(lock)
        try:
            text = path.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as exc:
            raise SettingsError("urdf", f"cannot read {urdf} as UTF-8 text: {exc}") from None
        _check_masses(text, urdf)
        self.urdf_text = dynamics_urdf(text, self.lock)
        try:
            self.model = pin.buildModelFromXML(self.urdf_text)
        except Exception as exc:   # pinocchio raises a bare ValueError/RuntimeError on bad URDF
            raise SettingsError("urdf", f"cannot parse {urdf}: {exc}") from None
        model = self.model
        if model.nq != model.nv or model.nv != model.njoints - 1:
            kinds = [j.shortname() for j in model.joints[1:]]
            raise SettingsError("urdf", f"{urdf}: only revolute and prismatic joints are supported, got {kinds}")
        if model.nv == 0:
            raise SettingsError("urdf", f"{urdf}: no joint moves (none in the file, or every one locked): nothing to "
                                "control")
        self.data = model.createData()
        self.n = self.m = int(model.nv)
        self.name = name or path.stem
        self.joint_names = tuple(model.names[1:])
        try:
            B = np.asarray(model.damping if damping is None else damping, dtype=float).ravel()
        except (TypeError, ValueError):
            raise SettingsError("damping", f"must be {self.n} finite values ≥ 0, got {damping!r}") from None
        if B.shape != (self.n,) or not np.all(np.isfinite(B)) or np.any(B < 0):
            raise SettingsError("damping", f"must be {self.n} finite values ≥ 0, got {B.tolist()}")
        self.damping = B
        self._lower = np.tril_indices(self.n, -1)
        self._pin = pin
        self._casadi_fg = self._casadi_key = None
        # a moving link without mass or inertia makes M(q) singular: f and g would be NaN at every state
        M0 = self.mass_matrix(np.zeros(self.n))
        if not (np.all(np.isfinite(M0)) and np.all(np.linalg.eigvalsh(M0) > 0.0)):
            raise SettingsError("urdf", f"{urdf}: the joint-space inertia M(q) at q = 0 is not positive definite "
                                "(a moving link without mass or inertia?)")

    @classmethod
    def from_robot(cls, name: str, lock=None) -> "URDFArm":
        """A robot of example-robot-data by name (``panda``: fingers locked; ``ur5``)."""
        path = robot_urdf(name)
        return cls(path, lock=ROBOTS[name][1] if lock is None else lock, name=name)

    # ------------------------------------------------------------------ numeric (Pinocchio)
    def mass_matrix(self, q) -> np.ndarray:
        """The joint-space inertia matrix ``M(q)`` (Pinocchio's CRBA) at the joint angles ``q``."""
        M = np.array(self._pin.crba(self.model, self.data, np.asarray(q, dtype=float)))
        M[self._lower] = M.T[self._lower]       # crba fills the upper triangle only
        return M

    def bias(self, q, qd) -> np.ndarray:
        """``nle(q, q̇) + B q̇`` at the joint angles ``q`` and velocities ``qd``: every joint torque that is not inertial."""
        qd = np.asarray(qd, dtype=float)
        return self._pin.nonLinearEffects(self.model, self.data, np.asarray(q, dtype=float), qd) + self.damping * qd

    def fg(self, x, xdot):
        pin, model, data = self._pin, self.model, self.data
        q = np.asarray(x, dtype=float).reshape(self.n)
        v = np.asarray(xdot, dtype=float).reshape(self.n)
        # aba(q, v, τ) = M⁻¹(τ − nle): with τ = −B v it is the drift, damping included.
        f = pin.aba(model, data, q, v, -self.damping * v).copy()
        return f, self.g(q, v)

    def g(self, x, xdot):
        """``g = M(q)⁻¹`` at the joint angles ``x`` (``xdot`` unused), without the articulated-body pass
        that ``fg`` makes for ``f``: the controllers ask for ``g`` alone at every sample."""
        g = np.array(self._pin.computeMinverse(self.model, self.data, np.asarray(x, dtype=float).reshape(self.n)))
        g[self._lower] = g.T[self._lower]       # computeMinverse fills the upper triangle only
        return g

    def accel(self, x, xdot, u):
        """``ẍ = f + g u = M⁻¹(u − nle − B q̇)`` at the joint angles ``x``, velocities ``xdot`` and torques
        ``u``, in one articulated-body pass (``aba`` with τ = u − B q̇), where ``fg`` needs that pass and
        ``M⁻¹``: what each stage of the simulator's RK4 asks for."""
        q = np.asarray(x, dtype=float).reshape(self.n)
        v = np.asarray(xdot, dtype=float).reshape(self.n)
        tau = np.asarray(u, dtype=float).reshape(self.n) - self.damping * v
        return self._pin.aba(self.model, self.data, q, v, tau).copy()

    # ------------------------------------------------------------------ both
    def _trace(self):
        """The recursive Newton–Euler graph of :meth:`dynamics` (the NMPC's model) as this arm's trace, checked
        against Pinocchio's ``fg`` at random states: the compiled loop and the compiled controller step run it
        as machine code (a Panda period 3–4× faster than the eager loop through Pinocchio).  The Python paths
        keep Pinocchio, faster there than CasADi's virtual machine (``fg`` 11.8 against 31 µs; a period's RK4
        149 against 427 µs): ``fg`` is this class's own, and the trace is not the eager engine's (:class:`_ArmTrace`)."""
        if type(self).fg is not URDFArm.fg or type(self).accel is not URDFArm.accel:
            # the RNEA graph would not be its model: the Python loop runs its own fg / accel
            return None, f"{type(self).__name__} evaluates fg or accel itself"
        return compile_plant(self, _ArmTrace)

    def dynamics(self, x, xdot, ops=NUMPY):
        if ops is NUMPY or getattr(ops, "name", "") == "numpy":
            return self.fg(x, xdot)
        key = np.asarray(self.damping, dtype=float).tobytes()
        if self._casadi_fg is None or self._casadi_key != key:   # the RNEA from the parsed placements and
            from .rnea_casadi import casadi_fg                    # inertias, again after a change of damping

            self._casadi_fg, self._casadi_key = casadi_fg(self.model, self.damping), key
        return self._casadi_fg(x, xdot)

    def to_dict(self) -> dict:
        return {"name": self.name, "urdf": self.urdf_path, "lock": list(self.lock), "n": self.n,
                "damping": self.damping.tolist()}

    def __getstate__(self):   # Pinocchio objects do not pickle: rebuild from the file
        return {"urdf": self.urdf_path, "lock": self.lock, "name": self.name, "damping": self.damping}

    def __setstate__(self, state):
        self.__init__(state["urdf"], lock=state["lock"], name=state["name"], damping=state["damping"])


class _ArmTrace(CompiledPlant):
    """A URDF arm's trace, for the compiled loop's tapes alone (``eager = False``: the simulator's Python loop
    integrates with Pinocchio), one RK4 step per tape (``UNROLL = 1``: the Panda's period of four steps as
    one straight-line function took 8.1 s to compile, one step 1.5 s — once per machine, then loaded from
    the kernel cache)."""

    UNROLL = 1
    eager = False
