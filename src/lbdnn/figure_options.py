"""How a figure is drawn: which methods, log or linear axes, a time window, file formats, resolution.

Every figure function of the experiments takes one :class:`FigureOptions`; ``lbdnn plot DIR`` builds it
from its command line (``--methods``, ``--yscale``, ``--tmin``/``--tmax``, ``--format``, ``--dpi``).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from .errors import SettingsError

FORMATS = ("png", "pdf", "svg")


@dataclass(frozen=True)
class FigureOptions:
    """Drawing options shared by every figure."""

    methods: tuple[str, ...] | None = None
    """Draw only these methods (``None``: every method of the run)."""
    yscale: str = "log"
    """``log`` or ``linear``: the scale of the time-response panels' y axes."""
    tmin: float | None = None
    """Left end of the time axes (s); ``None``: the start of the run."""
    tmax: float | None = None
    """Right end of the time axes (s); ``None``: the end of the run."""
    formats: tuple[str, ...] = ("png", "pdf")
    """File formats written for each figure."""
    dpi: int = 150
    """Resolution of raster formats (dots per inch)."""

    def __post_init__(self):
        if self.yscale not in ("log", "linear"):
            raise SettingsError("--yscale", f"must be log or linear, got {self.yscale!r}")
        for name in ("tmin", "tmax"):
            v = getattr(self, name)
            if v is not None and not math.isfinite(v):
                raise SettingsError(f"--{name}", f"must be a finite time in s, got {v!r}")
        if self.tmin is not None and self.tmax is not None and not self.tmin < self.tmax:
            raise SettingsError("--tmax", f"must exceed --tmin = {self.tmin:g}, got {self.tmax:g}")
        bad = [f for f in self.formats if f not in FORMATS]
        if bad or not self.formats:
            raise SettingsError("--format", f"must be one or more of {', '.join(FORMATS)}, got {','.join(self.formats)!r}")
        if not (isinstance(self.dpi, int) and 20 <= self.dpi <= 1200):
            raise SettingsError("--dpi", f"must be an integer in [20, 1200], got {self.dpi!r}")

    def select(self, results: dict) -> dict:
        """``results`` restricted to :attr:`methods` (a method the run does not have is an error naming those it has)."""
        if self.methods is None:
            return dict(results)
        missing = [m for m in self.methods if m not in results]
        if missing:
            raise SettingsError("--methods", f"{', '.join(missing)} not in this run; it has {', '.join(results)}")
        return {m: results[m] for m in self.methods}

    def check_window(self, t_end: float) -> None:
        """Refuse a time window that holds none of a run sampled on ``[0, t_end]`` (an empty, meaningless figure)."""
        if self.tmin is not None and not self.tmin < t_end:
            raise SettingsError("--tmin", f"must be before the run's last sample, t = {t_end:g} s, got {self.tmin:g}")
        if self.tmax is not None and not self.tmax > 0:
            raise SettingsError("--tmax", f"must be after the run's start, t = 0, got {self.tmax:g}")

    def xlim(self, ax, t_end: float) -> None:
        """Apply the time window to ``ax`` (default: the whole run, ``[0, t_end]``)."""
        ax.set_xlim(0.0 if self.tmin is None else self.tmin, t_end if self.tmax is None else self.tmax)

    def window(self, t):
        """Boolean mask of the samples of ``t`` inside the time window."""
        import numpy as np

        t = np.asarray(t)
        m = np.ones(t.shape, dtype=bool)
        if self.tmin is not None:
            m &= t >= self.tmin
        if self.tmax is not None:
            m &= t <= self.tmax
        return m


DEFAULT = FigureOptions()


# ----------------------------------------------------------------------------- small drawing helpers

def shade(ax, intervals, label: bool = False) -> None:
    """Grey bands over the feedback-denied intervals (one legend entry when ``label``)."""
    for i, (a, b) in enumerate(intervals):
        ax.axvspan(a, b, color="0.87", zorder=0, lw=0, label="feedback denied" if (label and i == 0) else None)


#: below this an axis' range is singular to matplotlib (``transforms.nonsingular``: ~2e-287), which warns and
#: widens it: such a range is drawn as [0, 1] instead
SMALLEST_RANGE = 1e-280


def fit_ylim(ax, arrays, yscale: str, pad: float = 1.25) -> None:
    """y limits that hold the data and no empty decades: the 0.5th percentile to the maximum (log), or 0 to
    the maximum (linear), of every array in ``arrays``."""
    import numpy as np

    vals = np.concatenate([np.asarray(a, dtype=float).ravel() for a in arrays]) if arrays else np.array([])
    vals = vals[np.isfinite(vals)]
    if not vals.size:
        return
    top = float(vals.max())
    if yscale == "log":
        pos = vals[vals > SMALLEST_RANGE]
        if not pos.size:
            return
        ax.set_yscale("log")
        ax.set_ylim(float(np.percentile(pos, 0.5)) / pad, top * pad)
    else:
        low = min(0.0, float(vals.min()))
        high = top * (1 + (pad - 1) / 2) if top > 0 else 1.0
        ax.set_ylim(*((low, high) if high - low > SMALLEST_RANGE else (0.0, 1.0)))


def plain_log_labels(ax) -> None:
    """Label a log y axis with plain numbers (``0.6``, ``2``) instead of ``6 × 10⁻¹``, on the ticks
    matplotlib chose to label — for an axis spanning a decade or two of moderate values, where the
    scientific labels of its minor ticks crowd each other (the ablation's box plots)."""
    from matplotlib.ticker import Formatter

    class Plain(Formatter):
        def __init__(self, inner):
            self.inner = inner

        def set_axis(self, axis):
            super().set_axis(axis)
            self.inner.set_axis(axis)

        def set_locs(self, locs):
            self.inner.set_locs(locs)

        def __call__(self, x, pos=None):
            return f"{x:g}" if self.inner(x, pos) else ""

    ax.yaxis.set_major_formatter(Plain(ax.yaxis.get_major_formatter()))
    ax.yaxis.set_minor_formatter(Plain(ax.yaxis.get_minor_formatter()))
