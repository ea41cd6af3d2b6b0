import os

os.environ.setdefault("MPLBACKEND", "Agg")

from hypothesis import settings  # noqa: E402

settings.register_profile("ci", max_examples=40, deadline=None)
settings.load_profile("ci")


_WARM_LOOP = """
import tempfile
from lbdnn.cli import main
with tempfile.TemporaryDirectory() as d:
    main(["run", "two-link", "--methods", "composite,tracking,observer,pd", "--duration", "0.2", "--out", d + "/o",
          "--no-progress"])
"""
_WARM_STEP = """
import numpy as np
from lbdnn.experiments import common, preset, registry
cfg = preset("two-link", "paper")
for compiled in (True, False):
    plant, ref = registry.build_plant(cfg), registry.build_reference(cfg)
    net = common.build_network(cfg)
    ctrl = common.build_controller(cfg, "composite", plant, ref, network=net, theta0=common.initial_weights(cfg, net))
    ctrl.compiled_step = compiled
    for k in range(3):
        ctrl.step(0.01 * k, np.zeros(2 * plant.n))
"""


def pytest_configure(config):
    """On an empty kernel cache with several test workers: compile the kernels first, in two processes side
    by side (the closed loop's; ``step()``'s and the controllers' Python methods'), instead of every worker
    compiling the same kernels at the same time.  Only a head start: whatever a test needs and finds
    missing it compiles itself, and a failure here is left for the tests to find."""
    import subprocess
    import sys

    if hasattr(config, "workerinput") or (getattr(config.option, "numprocesses", None) or 0) in (0, 1):
        return
    from lbdnn.jit import cache_dir

    if any(cache_dir().rglob("loop.closed_loop-*.nbi")):
        return
    procs = [subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
             for code in (_WARM_LOOP, _WARM_STEP)]
    for p in procs:
        try:
            p.wait(timeout=900)
        except subprocess.TimeoutExpired:
            p.kill()
