"""Disturbance models: Dryden variances and spectra, spatial correlation, gusts, shear, downwash."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from scipy.signal import welch

from shared.errors import ConfigError
from sim.physics.downwash import DownwashModel, WakeParams, wake_velocity
from sim.physics.gusts import GustTrain, one_minus_cosine
from sim.physics.turbulence import LEVELS_W20, DrydenField, _bank, dryden_params, dryden_psd
from sim.physics.wind import parse_wind
from skyform.cli import main


def test_dryden_low_altitude_parameters() -> None:
    su, sw, lu, lw = dryden_params(26.0, LEVELS_W20["moderate"])
    assert float(sw) == pytest.approx(1.543, abs=1e-3)  # 0.1 · 30 kt
    assert float(su) == pytest.approx(2.699, abs=1e-2)
    assert float(lu) == pytest.approx(139.1, abs=0.5)
    assert float(lw) == pytest.approx(26.0, abs=1e-6)


@pytest.mark.parametrize(("order", "kind"), [(1, "u"), (2, "vw")])
def test_dryden_filter_variance_and_spectrum(order: int, kind: str) -> None:
    sigma, length, v, dt, m, steps = 1.5, 40.0, 10.0, 0.1, 64, 16_384
    rng = np.random.default_rng(1)
    bank = _bank(np.full(m, sigma), np.full(m, length), v, order, dt, rng)
    assert float(np.einsum("mi,mi->m", bank.c, bank.c).min()) > 0
    ys = np.empty((steps, m))
    for k in range(steps):
        bank.step(rng)
        ys[k] = bank.out()
    assert float(ys.var()) == pytest.approx(sigma**2, rel=0.06)
    f, s = welch(ys, fs=1 / dt, axis=0, nperseg=2048)
    phi_est = s.mean(axis=1) / (2 * math.pi)  # per Hz → per rad/s, one-sided
    for fk in (0.01, 0.05, 0.2, 0.8):
        i = int(np.argmin(abs(f - fk)))
        want = float(dryden_psd(np.array(2 * math.pi * f[i]), sigma, length, v, kind))
        assert phi_est[i] == pytest.approx(want, rel=0.3)


def test_turbulence_is_spatially_correlated() -> None:
    rng = np.random.default_rng(2)
    turb = DrydenField(LEVELS_W20["moderate"], 10.0, np.array([1.0, 0.0, 0.0]), rng)
    pos = np.array([[0.0, 0.0, 30.0], [2.0, 1.0, 30.5], [150.0, 0.0, 30.0]])
    out = np.array([turb.velocity(0.1 * k, pos) for k in range(3000)])
    near = np.corrcoef(out[:, 0, 2], out[:, 1, 2])[0, 1]
    far = np.corrcoef(out[:, 0, 2], out[:, 2, 2])[0, 1]
    assert near > 0.9
    assert abs(far) < 0.35


def test_one_minus_cosine_shape_and_travel() -> None:
    tau = np.array([-0.1, 0.0, 1.0, 2.0, 3.0, 4.0, 4.1])
    g = one_minus_cosine(tau, 3.0, 4.0)
    np.testing.assert_allclose(g, [0, 0, 1.5, 3.0, 1.5, 0, 0], atol=1e-12)
    train = GustTrain(3.0, 4.0, np.array([0.0, 1.0, 0.0]), 6.0, np.array([10.0]))
    pos = np.array([[0.0, 0.0, 20.0], [0.0, 12.0, 20.0]])  # second drone 2 s downwind
    v = train.velocity(12.0, pos)
    assert v[0, 1] == pytest.approx(3.0)
    assert v[1, 1] == pytest.approx(0.0, abs=1e-12)
    assert train.velocity(14.0, pos)[1, 1] == pytest.approx(3.0)
    assert np.all(v[:, [0, 2]] == 0)


def test_log_law_shear_and_presets() -> None:
    w = parse_wind("steady=6@270,shear", 3)
    v = w.velocity(0.0, np.array([[0, 0, 10.0], [0, 0, 2.0], [0, 0, 40.0]]))
    assert v[0, 1] == pytest.approx(6.0)  # from the west, blows east, speed given at 10 m
    assert 0 < v[1, 1] < 6.0 < v[2, 1]
    moderate = parse_wind("moderate,steady=8@90", 2)
    assert sum(type(c).__name__ == "SteadyWind" for c in moderate.components) == 1


def test_same_seed_same_wind() -> None:
    pos = np.tile([0.0, 0.0, 20.0], (4, 1))
    a = [parse_wind("severe", 4, 7).velocity(0.02 * k, pos) for k in range(3)]
    b = [parse_wind("severe", 4, 7).velocity(0.02 * k, pos) for k in range(3)]
    np.testing.assert_array_equal(np.array(a), np.array(b))


def test_downwash_only_inside_the_wake() -> None:
    p = WakeParams()
    assert wake_velocity(np.array([2.0]), np.array([0.0]), p)[0] < -0.5
    assert wake_velocity(np.array([2.0]), np.array([1.0]), p)[0] == 0.0  # outside the cone
    assert wake_velocity(np.array([-2.0]), np.array([0.0]), p)[0] == 0.0  # above, not below
    assert wake_velocity(np.array([p.dz_max + 0.1]), np.array([0.0]), p)[0] == 0.0
    pos = np.array([[0, 0, 20.0], [0.1, 0, 22.0], [5, 0, 20.0], [5, 0, 10.0]])
    w = DownwashModel().velocity(0.0, pos)
    assert w[0, 2] < -0.5  # under drone 1
    assert w[1, 2] == 0.0
    assert w[2, 2] == 0.0
    assert w[3, 2] == 0.0  # 10 m below: beyond the wake's reach
    assert np.all(w[:, :2] == 0)


@pytest.mark.parametrize(
    ("spec", "says"),
    [
        ("steady=5@2700", "steady wind direction out of range"),  # a typo for 270
        ("steady=5@-90", "steady wind direction out of range"),
        ("turb=extreme", "expected light|moderate|severe or W20 in m/s"),
    ],
)
def test_wind_spec_typos_are_refused(spec: str, says: str) -> None:
    with pytest.raises(ConfigError) as ei:
        parse_wind(spec, 3)
    assert says in str(ei.value), str(ei.value)
    assert "--wind" in str(ei.value)
    parse_wind("steady=5@360,turb=moderate", 3)  # the edges of the range still parse
    parse_wind("steady=5@0,turb=12", 3)


@pytest.mark.parametrize(
    ("spec", "says"),
    [
        ("", "empty wind spec"),
        (",", "empty wind item in ','"),
        ("steady=5@270,", "empty wind item"),
        ("moderate,,gust=2", "empty wind item"),
        ("moderate,none", "wind preset 'none' combined with other items"),
        ("calm,steady=5@270", "wind preset 'calm' combined with other items"),
    ],
)
def test_empty_and_mixed_calm_wind_specs_are_refused(spec: str, says: str) -> None:
    """They used to rehearse in calm (or, for ``moderate,none``, in moderate) without a word."""
    with pytest.raises(ConfigError) as ei:
        parse_wind(spec, 3)
    assert says in str(ei.value), str(ei.value)
    assert "--wind" in str(ei.value)
    assert parse_wind("none", 3).components == []
    assert parse_wind(" calm ", 3).components == []


def test_cli_refuses_an_empty_wind_item(capsys: pytest.CaptureFixture[str]) -> None:
    show = Path(__file__).resolve().parents[3] / "shows" / "default.json"
    assert main(["rehearse", str(show), "--wind", ",", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("skyform rehearse: error: empty wind item"), err
    assert "at --wind (" in err
