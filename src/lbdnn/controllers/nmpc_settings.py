"""Settings of the NMPC baseline (importable without CasADi; used by :mod:`lbdnn.config`)."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import SettingsError, check_integer, check_number

_SOLVERS = ("sqp", "ipopt")
_QPSOLS = ("qrqp", "osqp", "qpoases", "daqp", "hpipm")
_HESSIANS = ("gauss-newton", "exact")


@dataclass(frozen=True)
class NMPCSettings:
    """Settings of :class:`NMPC`; defaults are the paper's two-link MPC."""

    horizon: int = 5
    """Prediction horizon ``N`` (number of inputs and of predicted stages), ≥ 1."""
    dt_model: float = 0.01
    """Forward-Euler step of the internal model (s), > 0; stage ``i`` is at ``t + i·dt_model``."""
    q_e: float = 1.0
    """Position-error weight, ``Q_e = q_e·I`` (≥ 0)."""
    q_r: float = 1.0
    """Filtered-error weight, ``Q_r = q_r·I`` (≥ 0)."""
    r_u: float = 1e-4
    """Input weight, ``R = r_u·I`` (> 0, keeps the NLP strictly convex in ``u`` near the solution)."""
    u_max: float | tuple[float, ...] = 50.0
    """Box bound ``|u_j| ≤ u_max_j``: one positive scalar for all inputs or one per input (length ``m``)."""
    solver: str = "sqp"
    """NLP solver: ``"sqp"`` (CasADi ``sqpmethod``, the default: fastest measured, see the
    benchmarks) or ``"ipopt"`` (interior point)."""
    qpsol: str = "qrqp"
    """QP solver of the SQP method: ``"qrqp"`` (default), ``"osqp"``, ``"qpoases"``, ``"daqp"``,
    ``"hpipm"``; ignored by IPOPT."""
    hessian: str = "gauss-newton"
    """Hessian of the SQP subproblems: ``"gauss-newton"`` (default; the cost is a sum of squares,
    so ``2 JᵀJ`` is a positive semi-definite approximation that keeps every QP convex) or
    ``"exact"`` (exact Lagrangian Hessian, its eigenvalues clipped to be positive definite). IPOPT always
    uses the exact Hessian."""
    max_iter: int = 20
    """Maximum NLP iterations per solve (≥ 1). Reaching it counts as a solver failure."""
    tol: float = 1e-6
    """Optimality tolerance (SQP: ``tol_du`` and ``tol_pr``; IPOPT: ``tol``), > 0."""
    expand: bool = True
    """Expand the problem to SX (scalar) expressions before building derivatives (faster)."""
    jit: bool = False
    """Compile the NLP functions to C with gcc at construction (``compiler="shell"``, about 1 s),
    in a private temporary directory removed afterwards (nothing is cached; construction
    briefly changes the process's working directory to it). If compilation fails, a warning is logged
    and the interpreted functions are used."""
    jit_flags: tuple[str, ...] = ("-O1",)
    """Compiler arguments for ``jit``, one word each (``"-O1"``, ``"-march=native"``, ``"-isystem"``,
    ``"/usr/include"``); each reaches the compiler as that one word (CasADi runs the compiler through a shell:
    lbdnn quotes every word, so none is read as shell syntax)."""
    warm_start_dual: bool = True
    """Warm start the bound multipliers too (IPOPT: ``warm_start_init_point``)."""

    def __post_init__(self):
        check_integer("horizon", self.horizon, 1)
        from ..limits import check_count

        check_count("horizon", int(self.horizon), "horizon", "NMPC prediction stages")
        check_number("dt_model", self.dt_model)
        check_number("q_e", self.q_e, allow_zero=True)
        check_number("q_r", self.q_r, allow_zero=True)
        check_number("r_u", self.r_u)
        if isinstance(self.u_max, (tuple, list, np.ndarray)):
            if len(self.u_max) == 0:
                raise SettingsError("u_max", "must not be empty")
            for v in self.u_max:
                check_number("u_max", v)
            object.__setattr__(self, "u_max", tuple(float(v) for v in self.u_max))
        else:
            check_number("u_max", self.u_max)
        if self.solver not in _SOLVERS:
            raise SettingsError("solver", f"must be one of {_SOLVERS}, got {self.solver!r}")
        if self.qpsol not in _QPSOLS:
            raise SettingsError("qpsol", f"must be one of {_QPSOLS}, got {self.qpsol!r}")
        if self.hessian not in _HESSIANS:
            raise SettingsError("hessian", f"must be one of {_HESSIANS}, got {self.hessian!r}")
        check_integer("max_iter", self.max_iter, 1)   # 0 fails every solve (the run stops at the fifth)
        check_number("tol", self.tol)
        for name in ("expand", "jit", "warm_start_dual"):
            if not isinstance(getattr(self, name), bool):
                raise SettingsError(name, f"must be True or False, got {getattr(self, name)!r}")
        if isinstance(self.jit_flags, str) or not all(isinstance(f, str) for f in self.jit_flags):
            raise SettingsError("jit_flags", f"must be a tuple of strings, got {self.jit_flags!r}")
        for i, flag in enumerate(self.jit_flags):
            if not flag or "\0" in flag or "\n" in flag:   # (each reaches the compiler as one word, quoted)
                raise SettingsError(f"jit_flags[{i}]", f"must be one non-empty compiler argument, got {flag!r}")
        object.__setattr__(self, "jit_flags", tuple(self.jit_flags))

    def validate(self, prefix: str = "mpc.") -> None:
        """Checked in ``__post_init__``; kept for the settings loader's uniform interface."""
