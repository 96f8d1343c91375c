"""A turn is told from a contact (cpgjax.proximity): only distinct parts of a path closer than 1 % of its size are
refused as a contact; a sharp turn, a cusp or a hairpin is named as what it is."""
import numpy as np
import pytest

from cpgjax import cycle as cyc
from cpgjax import demonstration as dm
from cpgjax import margins, proximity, shapes
from cpgjax.errors import InputError
from cpgjax.fit import default_config
from cpgjax.fit.pipeline import prepare
from cpgjax.fit.tube import normalisation

PH = 2 * np.pi * np.arange(2048) / 2048


def _normalised(f, k=40):
    coef, _ = cyc.fit_fourier(PH, f(PH), max_harmonics=k)
    _, scale = normalisation(coef)
    coef = coef.copy()
    coef[0] = 0.0
    return coef / scale


def _coil(a):
    """Two turns of a 3-D coil; at phase 0 and pi the strands pass 2a / (1 + a) apart (normalised)."""
    return lambda p: np.stack([np.cos(2 * p) * (1 + a * np.cos(p)), np.sin(2 * p) * (1 + a * np.cos(p)), 0.5 * np.sin(p)], -1)


def test_two_strands_half_a_percent_apart_are_a_contact_with_both_phases():
    coef = _normalised(_coil(0.0087))
    found = proximity.contacts(coef)
    assert len(found) == 1
    c = found[0]
    # The closest pair: one strand near phase 0, the other near pi; 2a/(1+a) = 0.0173 of a size of ~3.46 = 0.50 %.
    assert min(abs(np.angle(np.exp(1j * c.phase_a))), abs(np.angle(np.exp(1j * (c.phase_a - np.pi))))) < 0.05
    assert abs(abs(np.angle(np.exp(1j * (c.phase_b - c.phase_a)))) - np.pi) < 0.05
    assert 0.004 < c.distance < 0.006


def test_strands_two_percent_apart_are_no_contact():
    assert proximity.contacts(_normalised(_coil(0.036))) == []


def test_contact_refused_in_one_line_naming_phases_and_distance():
    coef, _ = cyc.fit_fourier(PH, _coil(0.0087)(PH), max_harmonics=6)
    with pytest.raises(InputError, match=r"two distinct parts of the cycle, at phases .* come within 0\.[45]\d% ") as e:
        prepare(cyc.Cycle(coef, 1.0), default_config(), "coil")
    assert "\n" not in str(e.value)


def test_figure_eight_crossing_is_a_contact():
    coef = _normalised(lambda p: np.stack([np.sin(p), np.sin(2 * p) / 2], -1))
    c = proximity.contacts(coef)[0]
    assert c.distance < 0.003


@pytest.mark.parametrize("shape", ["teardrop", "heart_cusps", "star", "gait", "superellipse", "heart", "waist"])
def test_turns_cusps_and_waists_are_no_contact(shape):
    assert proximity.contacts(_normalised(shapes.get(shape), 60)) == []


def test_a_hairpin_s_strokes_are_a_turn_and_a_lobe_s_are_not():
    spike = lambda p: shapes.teardrop(p, m=3.0)  # noqa: E731 - strokes 1e-3 apart 3 % from the tip
    coef = _normalised(spike, 60)
    assert proximity.is_turn(coef, 0.2, 2 * np.pi - 0.2)  # either side of the tip at phase 0
    narrow = _normalised(lambda p: shapes.waist(p, gap=0.002), 8)  # a neck between two big lobes
    assert not proximity.is_turn(narrow, np.pi / 2, 3 * np.pi / 2)


def test_self_touching_stroke_is_named_a_turn_not_a_contact():
    pts = np.stack([np.cos(PH), 1e-4 * np.sin(PH), 0.5 * np.cos(PH)], -1)
    coef, _ = cyc.fit_fourier(PH, pts, max_harmonics=3)
    _, scale = normalisation(coef)
    coef[0] = 0.0
    with pytest.raises(InputError, match="doubles back near phase") as e:
        margins.build(coef / scale, n=256)
    assert "distinct parts" not in str(e.value)


def test_a_cusp_is_named_a_sharp_turn():
    cf = dm.extract_cycle(shapes.make_demo("heart_cusps", noise=0.005, seed=0), 100.0)
    with pytest.raises(InputError, match=r"turns too sharply near phase .*radius of curvature") as e:
        prepare(cf.cycle, default_config(turn_floor=0.0, round_radius=0.0), "heart")  # rounding off (the default learns it)
    assert "distinct parts" not in str(e.value)


def test_noise_at_a_tip_is_named_a_tiny_loop_not_a_figure_eight():
    cf = dm.extract_cycle(shapes.make_demo("teardrop", noise=0.005, seed=0), 100.0)
    with pytest.raises(InputError, match="tiny loop at a sharp turn"):
        dm.check_planar_simple(cf.cycle)
