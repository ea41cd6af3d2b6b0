"""Nonlinear model predictive control with the true model (a baseline of the paper).

The NLP, built once in the constructor with CasADi ``nlpsol`` and solved at
every control period, is (single shooting, decision variables ``u_0..u_{N−1}``)::

    minimise   Σ_{i=1..N}  e_iᵀ Q_e e_i + r_iᵀ Q_r r_i + u_{i−1}ᵀ R u_{i−1}
    subject to |u_{i,j}| ≤ u_max_j                       (box bounds only)

with the model discretized by forward Euler at ``dt_model``::

    x_0 = x(t),  ẋ_0 = ẋ(t)                               (the measurement)
    x_{i+1} = x_i + dt_model ẋ_i
    ẋ_{i+1} = ẋ_i + dt_model (f(x_i, ẋ_i) + g(x_i, ẋ_i) u_i),   i = 0..N−1

and ``e_i = x_i − x_d(t + i·dt_model)``, ``r_i = (ẋ_i − ẋ_d(t + i·dt_model)) + α1 e_i``
for ``i = 1..N``: the state reached after applying ``u_0..u_{i−1}`` is compared with
the reference at that instant, and the input penalty of stage ``i`` is on the input
``u_{i−1}`` that leads to it.  (The paper's ``u_i`` for ``i = 1..N`` is read as
"the ``i``-th input of the horizon".)  ``e_0, r_0`` do not depend on the inputs and
are left out.  ``f`` and ``g`` come from ``plant.dynamics(x, ẋ, casadi_ops())`` — the
plant's own equations, built symbolically — never from a hand-written copy.

The parameters of the NLP are ``[x_0; ẋ_0; x_d(t+dt..t+N dt); ẋ_d(t+dt..t+N dt); s]``, where
``s = max(1, J(warm start))`` divides the objective (same minimizer; it makes the solver
tolerances relative far from the reference, where the cost is huge).
Each solve is warm-started from the previous solution shifted by one stage
(last stage repeated), primal and bound multipliers.  Only ``u_0`` is applied.

While feedback is lost the prediction starts from ``x_d(t), ẋ_d(t)`` as if
it were the current state.

Robustness: if the solver reports failure or returns non-finite values, the
previous input (zero at the first step) is applied, ``solver_failures`` is
incremented and a warning is logged on ``lbdnn.nmpc``.  The returned input is
always finite and inside the box (solver results are clipped onto the box to
remove tolerance-level violations).  An NLP that fails from the start — its first
:data:`FAILED_FROM_THE_START` solves all failed — stops the run with a
:class:`~lbdnn.errors.ControllerError` naming the last status: its input would be
zero throughout, and a table of that run would not be an MPC's.
"""
from __future__ import annotations

import logging
import math
import os
import shlex
import shutil
import tempfile
import threading
import time
import numpy as np

from ..errors import ControllerError, SettingsError, check_number
from ..plants.base import Plant
from ..plants.ops import casadi_ops
from ..references import Reference
from .base import Controller
from .nmpc_settings import NMPCSettings

__all__ = ["NMPC", "NMPCSettings"]

log = logging.getLogger("lbdnn.nmpc")

#: a run whose first this many solves all failed stops (module docstring)
FAILED_FROM_THE_START = 5
_JIT_LOCK = threading.Lock()


_EMPTY = np.zeros(0)


class NMPC(Controller):
    """Receding-horizon NMPC on the plant's exact model (see the module docstring).

    Parameters
    ----------
    plant : Plant
        Provides ``dynamics(x, ẋ, ops)``; its CasADi form is the prediction model.
    reference : Reference
        ``x_d(t)``, sampled over the horizon at every step.
    settings : NMPCSettings
        Horizon, weights, bounds and solver options.
    alpha1 : float
        ``α1`` in ``r = ė + α1 e`` (the same value as the other methods).

    Attributes
    ----------
    solve_times : list[float]
        Wall time of every solve (s), ``time.perf_counter``.
    solver_failures : int
        Number of solves that failed (previous input applied).
    last_status : str
        The solver's return status of the latest solve.
    """

    method = "mpc"
    has_model = False

    def __init__(self, plant: Plant, reference: Reference, settings: NMPCSettings | None = None,
                 alpha1: float = 5.0):
        super().__init__(plant, reference)
        if settings is not None and not isinstance(settings, NMPCSettings):
            raise SettingsError("settings", f"must be an NMPCSettings (NMPCSettings(**{{…}}) of a mapping), got "
                                f"{type(settings).__name__}")
        self.settings = settings = settings if settings is not None else NMPCSettings()
        check_number("alpha1", alpha1, allow_zero=True)
        self.alpha1 = float(alpha1)
        self.m = m = plant.m
        self.N = settings.horizon
        if isinstance(settings.u_max, tuple):
            if len(settings.u_max) != m:
                raise SettingsError("u_max", f"has {len(settings.u_max)} entries but the plant has m = {m} inputs")
            self.u_max = np.array(settings.u_max, dtype=float)
        else:
            self.u_max = np.full(m, float(settings.u_max))
        self._lbx = np.tile(-self.u_max, self.N)
        self._ubx = np.tile(self.u_max, self.N)
        self.jit_active = False
        self._build()
        self.reset()

    # ------------------------------------------------------------------ build
    def _model_function(self):
        """CasADi Function ``(x, ẋ) -> (f, g)`` from the plant's own equations."""
        import casadi as ca

        n, m = self.n, self.m
        x = ca.SX.sym("x", n)
        xdot = ca.SX.sym("xdot", n)
        f, g = self.plant.dynamics(x, xdot, casadi_ops())
        f = ca.reshape(ca.SX(f), n, 1)
        g = ca.reshape(ca.SX(g), n, m)
        return ca.Function("plant_fg", [x, xdot], [f, g], ["x", "xdot"], ["f", "g"])

    def _build(self):
        import casadi as ca

        s = self.settings
        n, m, N, dt, a1 = self.n, self.m, self.N, s.dt_model, self.alpha1
        self.model_fg = self._model_function()
        U = ca.SX.sym("U", m * N)          # [u_0; u_1; ...; u_{N-1}]
        # NLP parameters: [x0; xd0; xr_1..xr_N; vr_1..vr_N; scale]
        Pfull = ca.SX.sym("P", 2 * n + 2 * n * N + 1)
        P, S = Pfull[:-1], Pfull[-1]
        x = P[:n]
        v = P[n:2 * n]
        XR = ca.reshape(P[2 * n:2 * n + n * N], n, N)
        VR = ca.reshape(P[2 * n + n * N:], n, N)
        res = []
        for i in range(N):
            u = U[i * m:(i + 1) * m]
            f, g = self.model_fg(x, v)
            x, v = x + dt * v, v + dt * (f + ca.mtimes(g, u))
            e = x - XR[:, i]
            r = (v - VR[:, i]) + a1 * e
            res += [math.sqrt(s.q_e) * e, math.sqrt(s.q_r) * r, math.sqrt(s.r_u) * u]
        res = ca.vertcat(*res)
        J = ca.dot(res, res)
        self._cost_fn = ca.Function("nmpc_cost", [U, Pfull], [J])  # unscaled; ignores `scale`
        # The objective is divided by a per-solve scale max(1, J(warm start)) (the last
        # parameter): same minimizer, but the absolute tolerances become relative ones far from
        # the reference, where J is huge (without it SQP stops with "search direction too small").
        res = res / ca.sqrt(S)
        self._nlp = {"x": U, "p": Pfull, "f": ca.dot(res, res)}

        opts = {"print_time": False, "expand": s.expand, "error_on_fail": False}
        if s.solver == "sqp":
            plugin = "sqpmethod"
            qp_opts = {"error_on_fail": False}
            if s.qpsol == "qrqp":
                qp_opts.update({"print_iter": False, "print_header": False, "print_info": False})
            elif s.qpsol == "osqp":
                qp_opts.update({"osqp": {"verbose": False, "eps_abs": 1e-9, "eps_rel": 1e-9,
                                         "polish": True, "max_iter": 4000}, "warm_start_primal": True})
            elif s.qpsol == "qpoases":
                qp_opts.update({"printLevel": "none", "sparse": False})
            elif s.qpsol == "hpipm":
                qp_opts.update({"hpipm": {"iter_max": 100}})
            opts.update({
                "qpsol": s.qpsol, "qpsol_options": qp_opts, "max_iter": s.max_iter,
                "tol_du": s.tol, "tol_pr": s.tol, "print_header": False, "print_iteration": False,
                "print_status": False,
            })
            if s.hessian == "gauss-newton":
                # ∇²(‖res‖²) ≈ 2 JᵀJ: PSD, so each QP is convex (R > 0 makes it strictly convex).
                lam_f = ca.SX.sym("lam_f")
                lam_g = ca.SX.sym("lam_g", 0)
                Jres = ca.jacobian(res, U)
                H = lam_f * 2 * ca.mtimes(Jres.T, Jres)  # full symmetric (sqpmethod requires it)
                opts["hess_lag"] = ca.Function("nlp_hess_l", [U, Pfull, lam_f, lam_g], [H],
                                               ["x", "p", "lam_f", "lam_g"], ["triu_hess_gamma_x_x"])
            else:
                opts["convexify_strategy"] = "eigen-clip"  # "regularize" stalls (measured)
        else:
            plugin = "ipopt"
            ip = {"print_level": 0, "sb": "yes", "max_iter": s.max_iter, "tol": s.tol,
                  "acceptable_iter": 0, "print_timing_statistics": "no"}
            if s.warm_start_dual:
                ip.update({"warm_start_init_point": "yes", "warm_start_bound_push": 1e-6,
                           "warm_start_mult_bound_push": 1e-6, "mu_init": 1e-4})
            opts["ipopt"] = ip
        self._plugin = plugin

        if s.jit:
            solver = self._build_jit(plugin, opts)
        else:
            solver = None
        if solver is None:
            solver = ca.nlpsol("nmpc", plugin, self._nlp, opts)
        self._solver = solver

    def _build_jit(self, plugin, opts):
        """Try to build the solver with C code generation; ``None`` (and a warning) on failure."""
        import casadi as ca

        tmp = tempfile.mkdtemp(prefix="lbdnn_nmpc_jit_")
        # CasADi writes the generated .c into the current directory (and refuses a path in
        # jit_name), so compile from inside the private directory; the lock serializes
        # concurrent constructions in this process.
        _JIT_LOCK.acquire()
        cwd = os.getcwd()
        try:
            os.chdir(tmp)
            jopts = dict(opts)
            jopts.update({"jit": True, "compiler": "shell", "jit_cleanup": False, "jit_temp_suffix": True,
                          "jit_name": "nmpc_jit",  # must be a bare name; "directory" says where
                          # "directory" is prefixed verbatim to file names, hence the separator.
                          # CasADi joins the flags into a command line that a shell runs: each quoted, one word
                          "jit_options": {"flags": [shlex.quote(f) for f in self.settings.jit_flags], "verbose": False,
                                          "compiler": "gcc", "directory": tmp + os.sep, "cleanup": False}})
            solver = ca.nlpsol("nmpc", plugin, self._nlp, jopts)
            # Exercise it once so a broken toolchain surfaces here, not in step().
            solver(x0=np.zeros(self.m * self.N), p=np.ones(2 * self.n + 2 * self.n * self.N + 1),
                   lbx=self._lbx, ubx=self._ubx)
            self.jit_active = True
            return solver
        except Exception as exc:  # compiler missing or failing: fall back to interpreted functions
            log.warning("NMPC jit compilation failed (%s); using interpreted CasADi functions", exc)
            return None
        finally:
            os.chdir(cwd)
            _JIT_LOCK.release()
            # CasADi's own clean-up is off (it would run at destruction, after this directory is
            # gone); the compiled library is already loaded, so removing the files is safe on POSIX.
            shutil.rmtree(tmp, ignore_errors=True)

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        super().reset()
        self.solve_times: list[float] = []
        self.solver_failures = 0
        self.last_status = ""
        self._u_prev = np.zeros(self.m)
        self._w0 = np.zeros(self.m * self.N)
        self._lam0 = np.zeros(self.m * self.N)
        self._no_lam = np.zeros(self.m * self.N)     # λ_x(0) without a dual warm start: nlpsol's default

    def _params(self, t: float, x: np.ndarray, xdot: np.ndarray) -> np.ndarray:
        dt, N = self.settings.dt_model, self.N
        XR, VR, _ = self.reference.sample(t + dt * np.arange(1, N + 1))   # (N, n) each: one traced call
        return np.concatenate([x, xdot, XR.ravel(), VR.ravel(), [1.0]])

    def _buffered(self, name: str, fn):
        """``fn`` called through numpy buffers (:class:`lbdnn.traced.Buffered`), made on first use and kept
        as ``name``: a buffer does not pickle, the CasADi function does."""
        buf = self.__dict__.get(name)
        if buf is None or buf.fn is not fn:
            from ..traced import Buffered

            buf = self.__dict__[name] = Buffered(fn)
        return buf

    def _cost(self, w: np.ndarray, p: np.ndarray) -> float:
        """The unscaled objective through numpy buffers (a tenth of a DM call's conversions)."""
        return float(self._buffered("_cost_buffer", self._cost_fn)(w, p)[0][0])

    def _nlp_solve(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray, dict]:
        """``(w, λ_x, stats)`` of one solve from the warm start, through numpy buffers: the same numbers as a
        call with a dict of arguments, without its conversions (215–295 against 505 µs a solve, measured)."""
        buf = self._buffered("_solver_buffer", self._solver)
        lam0 = self._lam0 if self.settings.warm_start_dual else self._no_lam
        # nlpsol's inputs in order: x0, p, lbx, ubx, lbg, ubg, lam_x0, lam_g0 (no constraints g: empty)
        out = buf(self._w0, p, self._lbx, self._ubx, _EMPTY, _EMPTY, lam0, _EMPTY)
        return out[0].copy(), out[3].copy(), buf.stats()

    def __getstate__(self):
        state = self.__dict__.copy()
        state.pop("_cost_buffer", None)
        state.pop("_solver_buffer", None)
        return state

    def _shift(self, w: np.ndarray) -> np.ndarray:
        m = self.m
        return np.concatenate([w[m:], w[-m:]])

    def _solve(self, t: float, x: np.ndarray, xdot: np.ndarray) -> np.ndarray:
        p = self._params(t, x, xdot)
        t0 = time.perf_counter()  # the solve time includes the objective scaling
        status = "unknown"
        ok = False
        try:
            J0 = float(self._cost(self._w0, p))
            p[-1] = max(1.0, J0) if math.isfinite(J0) else 1.0
            w, lam, stats = self._nlp_solve(p)
            status = str(stats.get("return_status", "unknown"))
            ok = bool(stats.get("success", False)) and np.all(np.isfinite(w)) and np.all(np.isfinite(lam))
            if bool(stats.get("success", False)) and not ok:
                status = f"{status} (non-finite solution)"
        except Exception as exc:  # never let a solver fault crash the control loop
            status = f"exception: {exc}"
            w = lam = None
        self.solve_times.append(time.perf_counter() - t0)
        self.last_status = status
        if ok:
            w = np.clip(w, self._lbx, self._ubx)
            u = w[:self.m].copy()
            self._w0 = self._shift(w)
            self._lam0 = self._shift(lam)
        else:
            self.solver_failures += 1
            if self.solver_failures == len(self.solve_times) == FAILED_FROM_THE_START:
                raise ControllerError(f"t = {t:g} s: the NMPC's first {FAILED_FROM_THE_START} solves all failed (last "
                                      f"status: {status}); check the [mpc] settings (dt_model, the weights)")
            log.warning("NMPC solver failed at t = %g s (status: %s); applying the previous input", t, status)
            u = self._u_prev.copy()
            if w is not None and np.all(np.isfinite(w)):
                self._w0 = self._shift(np.clip(w, self._lbx, self._ubx))
            else:
                self._w0 = self._shift(self._w0)
            self._lam0 = np.zeros_like(self._lam0)
        if not np.all(np.isfinite(u)):  # cannot happen; belt and braces
            u = np.zeros(self.m)
        u = np.clip(u, -self.u_max, self.u_max)
        self._u_prev = u
        return u.copy()

    # ------------------------------------------------------------------ laws
    def _closed_loop(self, t, dt, x, xdot):
        return self._solve(t, np.asarray(x, dtype=float), np.asarray(xdot, dtype=float))

    def _open_loop(self, t):
        """Feedback lost: predict from ``x_d(t), ẋ_d(t)`` as if it were the current state."""
        xr, vr, _ = self.reference.at(t)
        return self._solve(t, np.asarray(xr, dtype=float), np.asarray(vr, dtype=float))

    # ------------------------------------------------------------------ stats
    def predicted_cost(self, t: float, x, xdot, U) -> float:
        """The NLP objective for inputs ``U`` (shape ``(N, m)``) from state ``(x, ẋ)`` at ``t``."""
        U = np.asarray(U, dtype=float).reshape(self.N, self.m).ravel()
        return float(self._cost_fn(U, self._params(t, np.asarray(x, float), np.asarray(xdot, float))))

    def solve_stats(self) -> dict:
        """Median and 95th-percentile solve time (ms), failures and number of solves."""
        ts = np.asarray(self.solve_times) * 1e3
        return {
            "solve_ms_median": float(np.median(ts)) if ts.size else float("nan"),
            "solve_ms_p95": float(np.percentile(ts, 95)) if ts.size else float("nan"),
            "solver_failures": int(self.solver_failures),
            "solves": int(ts.size),
        }

    def diagnostics(self) -> dict:
        return {"solve_ms": self.solve_times[-1] * 1e3 if self.solve_times else float("nan"),
                "solver_failures": self.solver_failures}
