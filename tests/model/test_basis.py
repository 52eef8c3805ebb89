import numpy as np
import pytest

from phasefilter.model.basis import GaussianBasis


@pytest.mark.parametrize("outside", ["clamp", "extend"])
def test_rows_sum_to_one_and_shapes(outside):
    basis = GaussianBasis(20, outside=outside)
    z = np.linspace(-0.5, 1.5, 101).reshape(1, 101)
    psi = basis(z)
    assert psi.shape == (1, 101, 20)
    np.testing.assert_allclose(psi.sum(axis=-1), 1.0, atol=1e-12)
    assert np.isfinite(basis(np.array([-1e6, 1e6]))).all()


@pytest.mark.parametrize("outside", ["clamp", "extend"])
def test_derivative_matches_central_difference(outside):
    basis = GaussianBasis(8, outside=outside)
    z = np.linspace(0.01, 0.99, 37) if outside == "clamp" else np.linspace(-0.3, 1.3, 37)
    eps = 1e-6
    numeric = (basis(z + eps) - basis(z - eps)) / (2 * eps)
    np.testing.assert_allclose(basis.derivative(z), numeric, atol=1e-6, rtol=1e-6)


def test_derivative_matches_spec_formula_from_unnormalised_bases():
    basis = GaussianBasis(6, width=0.02, outside="extend")
    z = np.array([0.13, 0.5, 0.91])
    b = np.exp(-((z[:, None] - basis.centres) ** 2) / (2 * 0.02))
    db = b * (-(z[:, None] - basis.centres) / 0.02)
    expected = (db * b.sum(1, keepdims=True) - b * db.sum(1, keepdims=True)) / b.sum(
        1, keepdims=True
    ) ** 2
    np.testing.assert_allclose(basis.derivative(z), expected, atol=1e-10)


def test_clamp_holds_end_values_and_zero_derivative_outside():
    basis = GaussianBasis(10)
    np.testing.assert_array_equal(basis(np.array([1.4])), basis(np.array([1.0])))
    np.testing.assert_array_equal(basis(np.array([-0.2])), basis(np.array([0.0])))
    assert not basis.derivative(np.array([-0.1, 1.1])).any()


def test_default_width_is_squared_spacing():
    assert GaussianBasis(11).width == pytest.approx(0.01)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"n_basis": 1}, "n_basis >= 2"),
        ({"n_basis": 2.5}, "n_basis as an integer"),
        ({"n_basis": 5, "width": -1.0}, "width > 0"),
        ({"n_basis": 5, "outside": "wrap"}, "outside to be one of"),
    ],
)
def test_invalid_arguments(kwargs, match):
    with pytest.raises((ValueError, TypeError), match=match):
        GaussianBasis(**kwargs)


@pytest.mark.parametrize("outside", ["clamp", "extend"])
def test_compiled_value_and_derivative_equal_the_numpy_form(outside):
    """The Gaussian filters' bases and derivatives in one compiled pass (numba), against the
    numpy softmax, for phases inside, at and beyond both ends, in any array shape."""
    from phasefilter._core.kernels import kernel_available

    assert kernel_available()
    basis = GaussianBasis(20, outside=outside)
    z = np.concatenate([np.linspace(-0.4, 1.4, 61), [0.0, 1.0, -50.0, 50.0]]).reshape(5, 13)
    psi, dpsi = basis.value_and_derivative(z)
    zc, inside = basis._prepare(z)
    want_psi, want_dpsi = basis._numpy_value_and_derivative(zc, inside)
    assert psi.shape == dpsi.shape == (5, 13, 20)
    np.testing.assert_allclose(psi, want_psi, rtol=0, atol=1e-14)
    np.testing.assert_allclose(dpsi, want_dpsi, rtol=0, atol=1e-11 * np.abs(want_dpsi).max())
    assert np.abs(want_dpsi).max() > 1.0  # the derivative is not trivially zero
