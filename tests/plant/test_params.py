import dataclasses
import math

import pytest

from funnelgrasp.plant import FingerParams

DOCUMENTED_FIELDS = [
    "l_p",
    "l_d",
    "r_p",
    "r_d",
    "m_p",
    "m_d",
    "k_p",
    "k_d",
    "q_p0",
    "q_d0",
    "d_p",
    "d_d",
]

POSITIVE = {
    "l_p": "m",
    "l_d": "m",
    "r_p": "m",
    "r_d": "m",
    "m_p": "kg",
    "m_d": "kg",
    "k_p": "N·m/rad",
    "k_d": "N·m/rad",
}
NONNEGATIVE = {"d_p": "N·m·s/rad", "d_d": "N·m·s/rad"}


def test_fields_are_exactly_the_documented_ones():
    assert [f.name for f in dataclasses.fields(FingerParams)] == DOCUMENTED_FIELDS


def test_defaults_are_table_two():
    p = FingerParams()
    assert (p.l_p, p.l_d, p.r_p, p.r_d, p.m_p, p.m_d) == (
        0.1,
        0.1,
        0.02,
        0.012,
        0.02,
        0.02,
    )
    assert (p.k_p, p.k_d) == (0.043, 0.185)
    assert p.q_p0 == pytest.approx(math.pi / 10)
    assert p.q_d0 == pytest.approx(math.pi / 3)
    assert (p.d_p, p.d_d) == (5e-3, 5e-3)


def test_frozen():
    with pytest.raises(dataclasses.FrozenInstanceError, match="cannot assign"):
        FingerParams().l_p = 1.0  # type: ignore[misc]


@pytest.mark.parametrize("name", sorted(POSITIVE))
@pytest.mark.parametrize("bad", [0.0, -0.1, math.nan, math.inf])
def test_positive_fields_reject_bad_values(name, bad):
    with pytest.raises(
        ValueError, match=rf"^{name} must be .*\[{POSITIVE[name]}\], got"
    ) as err:
        FingerParams(**{name: bad})
    assert repr(bad) in str(err.value)


@pytest.mark.parametrize("name", sorted(NONNEGATIVE))
@pytest.mark.parametrize("bad", [-1e-9, math.nan, -math.inf, math.inf])
def test_damping_rejects_bad_values(name, bad):
    with pytest.raises(
        ValueError,
        match=rf"^{name} must be non-negative and finite, in \[0, inf\) \[N·m·s/rad\]",
    ) as err:
        FingerParams(**{name: bad})
    assert str(err.value).endswith(f"got {bad!r}")


@pytest.mark.parametrize("bad", ["0.1", True, None, [0.1]])
def test_non_numbers_are_rejected(bad):
    with pytest.raises(ValueError, match=r"^l_p must be positive and finite"):
        FingerParams(l_p=bad)


@pytest.mark.parametrize("name", ["d_p", "d_d"])
def test_zero_damping_is_allowed(name):
    assert getattr(FingerParams(**{name: 0.0}), name) == 0.0


@pytest.mark.parametrize("name", ["q_p0", "q_d0"])
@pytest.mark.parametrize("bad", [math.nan, math.inf, "pi"])
def test_rest_angles_must_be_finite(name, bad):
    with pytest.raises(
        ValueError, match=rf"^{name} must be a finite real number \[rad\]"
    ):
        FingerParams(**{name: bad})


def test_dict_and_json_round_trip():
    params = FingerParams(l_p=0.08, k_d=0.3, d_p=0.0)
    assert FingerParams.from_dict(params.to_dict()) == params
    assert FingerParams.from_json(params.to_json()) == params
    assert all(isinstance(v, float) for v in params.to_dict().values())


def test_from_dict_rejects_unknown_keys():
    with pytest.raises(TypeError, match="unexpected keyword argument 'r_a'"):
        FingerParams.from_dict({"r_a": 0.02})
