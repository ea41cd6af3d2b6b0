"""Labelled time-response results: arrays, ``.to_npz()``, ``.to_dataframe()``, ``.plot()``."""
from __future__ import annotations

import json
from dataclasses import dataclass, field

import numpy as np

from .io import _json_default, atomic_save_npz


@dataclass
class SimulationResult:
    """Log of one closed-loop run (true states; ``N`` samples at the control period)."""

    method: str
    """Controller's method name."""
    t: np.ndarray
    """Sample times, shape ``(N,)``."""
    x: np.ndarray
    """True positions ``x``, ``(N, n)``."""
    xd: np.ndarray
    """True velocities ``ẋ``, ``(N, n)``."""
    x_ref: np.ndarray
    """Reference ``x_d``, ``(N, n)``."""
    xd_ref: np.ndarray
    """Reference ``ẋ_d``, ``(N, n)``."""
    u: np.ndarray
    """Applied inputs, ``(N, m)``."""
    f_true: np.ndarray
    """True drift ``f(x, ẋ)``, ``(N, n)``."""
    f_est: np.ndarray | None = None
    """The controller's estimate of ``f`` (Φ(X, θ̂) or f̂), ``(N, n)``; ``None`` without a model."""
    lost: np.ndarray | None = None
    """True where state feedback was lost, ``(N,)``."""
    test_t: np.ndarray | None = None
    """Times of the test-set function error history."""
    test_err: np.ndarray | None = None
    """Test-set function error ``mean_i ‖f(X_i) − Φ(X_i, θ̂)‖`` at ``test_t``."""
    diagnostics: dict = field(default_factory=dict)
    """Per-sample controller diagnostics (e.g. ``theta_norm``, ``lambda_max_gamma_ub``)."""
    final_state: np.ndarray | None = None
    """True ``[x, ẋ]`` at the end of the run (after the last sample's hold)."""
    theta: np.ndarray | None = None
    """Final weights θ̂ (Lb-DNN methods)."""
    u_cmd: np.ndarray | None = None
    """Commanded inputs before the actuator faults (saturation, rate limit), ``(N, m)``; ``None`` without them."""
    y: np.ndarray | None = None
    """Measurements the controller received (NaN where the sample was lost), ``(N, 2n)``; logged with measurement faults."""
    faults: dict = field(default_factory=dict)
    """Per-sample fault flags (``dropout``, ``spike``, ``stuck``, ``saturated``, ``rate_limited``: bool ``(N,)``;
    ``drift_factor``: the drift multiplier ``(N,)``); empty without faults."""
    metadata: dict = field(default_factory=dict)
    """Provenance: ``settings`` (the run's settings as saved in ``metrics.json``), ``lbdnn_version``, … (JSON data)."""

    @property
    def e(self) -> np.ndarray:
        """Tracking error ``x − x_d``."""
        return self.x - self.x_ref

    def to_npz(self, path, metadata: dict | None = None) -> None:
        """Save all arrays atomically to ``path`` (``.npz``), with the provenance as JSON (``meta_json``):
        ``self.metadata`` updated by ``metadata``, plus the ``lbdnn_version`` that wrote the file."""
        from ._version import __version__

        arrays = {k: v for k, v in self._arrays().items() if v is not None}
        arrays["method"] = np.array(self.method)
        meta = {**self.metadata, **(metadata or {})}
        meta.setdefault("lbdnn_version", __version__)
        arrays["meta_json"] = np.array(json.dumps(meta, default=_json_default, allow_nan=False))
        atomic_save_npz(path, arrays)

    def _arrays(self) -> dict:
        out = {"t": self.t, "x": self.x, "xd": self.xd, "x_ref": self.x_ref, "xd_ref": self.xd_ref, "u": self.u,
               "f_true": self.f_true, "f_est": self.f_est, "lost": self.lost, "test_t": self.test_t,
               "test_err": self.test_err, "final_state": self.final_state, "theta": self.theta,
               "u_cmd": self.u_cmd, "y": self.y}
        out.update({f"diag_{k}": v for k, v in self.diagnostics.items()})
        out.update({f"fault_{k}": v for k, v in self.faults.items()})
        return out

    @classmethod
    def from_npz(cls, path) -> "SimulationResult":
        """Load a saved log (files written before provenance and fault logs load too, with empty ``metadata``)."""
        with open(path, "rb") as fh, np.load(fh, allow_pickle=False) as z:   # the file closes even if np.load fails
            d = {k: z[k] for k in z.files}
        diags = {k[5:]: d.pop(k) for k in list(d) if k.startswith("diag_")}
        flags = {k[6:]: d.pop(k) for k in list(d) if k.startswith("fault_")}
        method = str(d.pop("method"))
        meta = json.loads(str(d.pop("meta_json"))) if "meta_json" in d else {}
        known = set(cls.__dataclass_fields__)
        d = {k: v for k, v in d.items() if k in known}   # a newer file's extra arrays are ignored
        return cls(method=method, diagnostics=diags, faults=flags, metadata=meta, **d)

    @property
    def lbdnn_version(self) -> str | None:
        """The lbdnn version that wrote this log (``None`` for files from before it was recorded)."""
        return self.metadata.get("lbdnn_version")

    @property
    def settings(self) -> dict | None:
        """The run's settings as saved with the log (``None`` if not recorded)."""
        return self.metadata.get("settings")

    def to_dataframe(self):
        """A pandas view: one row per sample, columns ``t, x1.., xd1.., x_ref1.., u1.., e_norm, u_norm``."""
        import pandas as pd

        cols = {"t": self.t}
        for name, arr in (("x", self.x), ("xd", self.xd), ("x_ref", self.x_ref), ("xd_ref", self.xd_ref),
                          ("u", self.u), ("u_cmd", self.u_cmd), ("f", self.f_true), ("f_est", self.f_est)):
            if arr is not None:
                for i in range(arr.shape[1]):
                    cols[f"{name}{i + 1}"] = arr[:, i]
        cols["e_norm"] = np.linalg.norm(self.e, axis=1)
        cols["u_norm"] = np.linalg.norm(self.u, axis=1)
        if self.lost is not None:
            cols["feedback_lost"] = self.lost
        for k, v in self.diagnostics.items():
            cols[k] = v
        for k, v in self.faults.items():
            cols[f"fault_{k}"] = v
        return pd.DataFrame(cols)

    def to_csv(self, path) -> None:
        """Write :meth:`to_dataframe` to ``path`` as CSV, atomically."""
        from .io import atomic_write_text

        atomic_write_text(path, self.to_dataframe().to_csv(index=False))

    #: MATLAB variable name → field, in :meth:`to_mat` (``xd`` is ẋ, ``xdot`` in MATLAB to avoid the clash
    #: with the reference's ``x_d``).
    MAT_NAMES = {"t": "t", "x": "x", "xdot": "xd", "x_ref": "x_ref", "xdot_ref": "xd_ref", "u": "u",
                 "u_cmd": "u_cmd", "f": "f_true", "f_est": "f_est", "lost": "lost", "test_t": "test_t",
                 "test_err": "test_err", "theta": "theta", "final_state": "final_state", "y": "y"}

    def to_mat(self, path) -> None:
        """Save as a MATLAB ``.mat`` file at ``path`` (``scipy.io.savemat``, format 5, compressed), atomically.

        Variables (``N`` samples; absent ones are left out): ``t`` (N×1), ``x``, ``xdot``, ``x_ref``,
        ``xdot_ref`` (N×n), ``u`` (N×m), ``u_cmd`` (N×m, with actuator faults), ``f`` (true drift, N×n),
        ``f_est`` (the controller's estimate, N×n), ``lost`` (N×1, 1 where feedback was lost; uint8), ``test_t``,
        ``test_err`` (test-set function error history), ``theta`` (final θ̂, p×1), ``final_state``
        (2n×1), ``y`` (measurements, N×2n); ``diag_<name>`` and ``fault_<name>`` for each diagnostic and
        fault flag; ``method`` (char) and ``meta_json`` (char: the provenance, settings included, as JSON).
        In MATLAB: ``S = load('composite.mat'); plot(S.t, vecnorm(S.x - S.x_ref, 2, 2))``.
        """
        import io as _io

        from scipy.io import savemat

        from ._version import __version__
        from .io import atomic_write_bytes

        fields = self._arrays()
        out = {}
        for name, field_ in self.MAT_NAMES.items():
            v = fields.get(field_)
            if v is not None:
                v = np.asarray(v)
                out[name] = v.reshape(-1, 1) if v.ndim == 1 else v
        for k, v in fields.items():
            if (k.startswith("diag_") or k.startswith("fault_")) and v is not None:
                out[k] = np.asarray(v).reshape(-1, 1)
        out["method"] = self.method
        meta = dict(self.metadata)
        meta.setdefault("lbdnn_version", __version__)
        out["meta_json"] = json.dumps(meta, default=_json_default, allow_nan=False)
        buf = _io.BytesIO()
        savemat(buf, out, do_compression=True, oned_as="column")
        atomic_write_bytes(path, buf.getvalue())

    def plot(self, ax=None):
        """Tracking-error and control norms against time, on the axes ``ax`` (default a new figure); returns the figure."""
        import matplotlib.pyplot as plt

        if ax is None:
            fig, ax = plt.subplots(2, 1, sharex=True, figsize=(7, 5))
        else:
            fig = ax[0].figure
        ax[0].plot(self.t, np.linalg.norm(self.e, axis=1), label=self.method)
        ax[0].set_ylabel("‖e‖")
        ax[1].plot(self.t, np.linalg.norm(self.u, axis=1), label=self.method)
        ax[1].set_ylabel("‖u‖")
        ax[1].set_xlabel("t (s)")
        ax[0].legend()
        return fig
