import matplotlib
import numpy as np
import pytest

matplotlib.use("Agg")


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(20261213)


@pytest.fixture
def mplcleanup():
    import matplotlib.pyplot as plt

    yield
    plt.close("all")


@pytest.fixture
def sigint_default():
    """Ctrl-C raises KeyboardInterrupt here, even in a suite started with SIGINT
    ignored (a background job inherits SIG_IGN, and Python then keeps it)."""
    import signal

    before = signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, before)
