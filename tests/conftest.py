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
