import os

os.environ.setdefault("MPLBACKEND", "Agg")
if os.environ.get("PYTEST_XDIST_WORKER"):
    # the workers fill the cores already: a BLAS pool of its own per worker (and per process it starts) only
    # oversubscribes them (the numpy oracles' 157×157 products and SVDs ran 10-20 % slower on two threads)
    for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(_var, "1")

from hypothesis import settings  # noqa: E402

settings.register_profile("ci", max_examples=40, deadline=None)
settings.load_profile("ci")


def pytest_collection_modifyitems(items):
    # The hostile-input corpus is the longest file (one fixture: the kernels' warm-up, then 96 processes):
    # started first, its worker is not the one still running after the other has finished everything else
    # (`--dist loadfile` deals files out in this order).
    items.sort(key=lambda item: item.path.name != "test_hostile.py")
