"""Muscles scaled to the subject (issue 21 item 1; docs/model.md, "Scaled to the subject")."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sitstand_cli.errors import SitstandError
from sitstand_cli.model import muscles as mu


def test_reference_body_is_gait2392():
    # Gait 2392's bodies sum to 75.1646 kg (gait2392_thelen2003muscle.osim); ~1.80 m tall
    assert mu.REFERENCE_BODY["body_mass_kg"] == pytest.approx(75.1646, abs=1e-4)
    assert mu.REFERENCE_BODY["height_m"] == pytest.approx(1.80)


def test_reference_body_is_unchanged():
    ref = mu.load_muscle_params()
    same = mu.scale_to_subject(ref, mu.REFERENCE_BODY["body_mass_kg"], mu.REFERENCE_BODY["height_m"])
    np.testing.assert_allclose(same.fmax_n, ref.fmax_n, rtol=1e-14)
    np.testing.assert_allclose(same.length_m, ref.length_m, rtol=1e-14)
    np.testing.assert_allclose(same.moment_arm_m, ref.moment_arm_m, rtol=1e-14)


@pytest.mark.parametrize("mass, height", [(25.0, 1.25), (110.0, 1.80), (150.0, 2.1), (15.0, 1.0)])
def test_scaling_rule(mass, height):
    ref = mu.load_muscle_params()
    mp = mu.scale_to_subject(ref, mass, height, "male")
    m0, h0 = mu.REFERENCE_BODY["body_mass_kg"], mu.REFERENCE_BODY["height_m"]
    # lengths and moment arms ∝ height; F^max ∝ (mass × height) / height = mass (Handsfield 2014)
    np.testing.assert_allclose(mp.length_m, ref.length_m * height / h0, rtol=1e-14)
    np.testing.assert_allclose(mp.moment_arm_m, ref.moment_arm_m * height / h0, rtol=1e-14)
    np.testing.assert_allclose(mp.fmax_n, ref.fmax_n * mass / m0, rtol=1e-14)
    # muscle volume ∝ F^max × l^o ∝ mass × height
    assert np.sum(mp.fmax_n * mp.length_m) / np.sum(ref.fmax_n * ref.length_m) == pytest.approx(mass * height / (m0 * h0), rel=1e-12)
    assert mp.scaling["force_factor"] == pytest.approx(mass / m0, rel=1e-14)
    assert mp.scaling["length_factor"] == pytest.approx(height / h0, rel=1e-14)
    assert mp.as_dict()["scaling"]["body_mass_kg"] == mass


def test_torque_capacity_scales_with_mass_times_height():
    """Normalised lengths and velocities are unchanged at every angle, so every joint's isometric
    capacity scales with m h — as the body's gravitational torque does."""
    ref = mu.load_muscle_params()
    rng = np.random.default_rng(3)
    theta = mu.THETA_STAND + rng.uniform(-0.6, 0.6, (50, 4))
    dtheta = rng.uniform(-2, 2, (50, 4))
    mp = mu.scale_to_subject(ref, 95.0, 1.90, "male")
    factor = 95.0 * 1.90 / (mu.REFERENCE_BODY["body_mass_kg"] * mu.REFERENCE_BODY["height_m"])
    np.testing.assert_allclose(mu.normalized_lengths(theta, mp), mu.normalized_lengths(theta, ref), rtol=1e-12)
    np.testing.assert_allclose(mu.normalized_velocities(dtheta, mp), mu.normalized_velocities(dtheta, ref), rtol=1e-12)
    for a, b in zip(mu.max_joint_torques(theta, mp), mu.max_joint_torques(theta, ref)):
        np.testing.assert_allclose(a, b * factor, rtol=1e-12, atol=1e-9)


def test_subject_file_wins_unscaled(tmp_path):
    own = tmp_path / "m.toml"
    own.write_bytes(mu.default_muscle_file().read_bytes())
    mp = mu.subject_muscles(own, 110.0, 1.80, "male")
    assert mp.scaling is None and mp.source == str(own)
    np.testing.assert_array_equal(mp.fmax_n, mu.load_muscle_params().fmax_n)
    scaled = mu.subject_muscles(None, 110.0, 1.80, "male")
    assert scaled.scaling["force_factor"] == pytest.approx(110.0 / 75.1646)
    assert mu.subject_muscles(None, None, 1.80).scaling is None  # no mass: the file's numbers


@pytest.mark.parametrize("bad", [0.0, -1.0, math.nan, math.inf, True])
def test_bad_body_refused(bad):
    with pytest.raises(SitstandError, match="body_mass_kg must be a finite number > 0"):
        mu.scale_to_subject(mu.load_muscle_params(), bad, 1.7)


def test_report_shows_the_scaled_parameters():
    from sitstand_cli.report.invdyn import _muscle_params_table

    mp = mu.scale_to_subject(mu.load_muscle_params(), 110.0, 1.80, "male")
    body, out = [], {}
    _muscle_params_table({"muscle_params": mp.as_dict()}, body, out)
    html = "\n".join(body)
    assert "scaled to 110.0 kg, 1.80 m" in html and "×1.000 (height)" in html and f"×{110 / 75.1646:.3f} (mass" in html
    assert f"<td>{mp.fmax_n[mp.names.index('VAS')]:.0f}</td>" in html and html.count("<tr>") == 14
    assert out["muscle_params"]["scaling"]["force_factor"] == pytest.approx(110 / 75.1646)
    body2: list[str] = []
    _muscle_params_table({}, body2, {})  # an older summary without muscle_params: nothing shown
    assert body2 == []
