"""The band: margins never cross each other or the cycle, frames are smooth and close."""
import numpy as np
import pytest

from cpgjax import cycle as cyc
from cpgjax import fit, margins, shapes
from cpgjax.errors import InputError


def _coef(shape, n_harm=24):
    ph = 2 * np.pi * np.arange(1024) / 1024
    pts = shapes.get(shape)(ph)
    coef, _ = cyc.fit_fourier(ph, pts, max_harmonics=n_harm)
    center, scale = fit.normalisation(coef)
    coef = coef.copy()
    coef[0] = 0.0
    return coef / scale


def _segments_cross(a, b):
    """Do closed polylines a and b (or a with itself) properly intersect?"""
    def cross(u, v):
        return u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]
    pa, da = a, np.roll(a, -1, 0) - a
    pb, db = b, np.roll(b, -1, 0) - b
    den = cross(da[:, None], db[None])
    with np.errstate(divide="ignore", invalid="ignore"):
        s = cross(pb[None] - pa[:, None], db[None]) / den
        u = cross(pb[None] - pa[:, None], da[:, None]) / den
    hit = (np.abs(den) > 1e-14) & (s > 1e-9) & (s < 1 - 1e-9) & (u > 1e-9) & (u < 1 - 1e-9)
    if a is b:
        n = len(a)
        i = np.arange(n)
        sep = np.abs(i[:, None] - i[None])
        hit &= np.minimum(sep, n - sep) > 1
    return bool(hit.any())


@pytest.mark.parametrize("shape", ["ellipse", "bean", "heart"])
def test_margins_do_not_cross(shape):
    b = margins.build(_coef(shape), n=512)
    inner, outer = margins.margin_curves(b)
    for curve in (inner, outer):
        assert not _segments_cross(curve, curve)
        assert not _segments_cross(curve, b.c)
    assert not _segments_cross(inner, outer)
    # Each margin point's nearest cycle point is its own foot (the offset is below the reach).
    for curve, w in ((inner, b.inner), (outer, b.outer)):
        d = cyc.polyline_distance(curve, b.c)
        assert np.all(d > 0.95 * w)
    assert np.all(b.inner > 0) and np.all(b.outer > 0)


def test_heart_notch_narrows_the_band():
    b = margins.build(_coef("heart"), n=512)
    # Where the notch is (outer side concave), the outer width is limited by the reach, below the cap.
    size = np.linalg.norm(b.c.max(0) - b.c.min(0))
    assert b.outer.min() < 0.5 * 0.12 * size
    assert np.all(b.outer <= 0.45 * b.reach_out + 1e-12)


@pytest.mark.parametrize("shape", ["trefoil3d", "limbs4d"])
def test_nd_frame_orthonormal_smooth_closed(shape):
    b = margins.build(_coef(shape), n=512)
    m, d, k = b.frame.shape
    assert k == d - 1
    t = b.dc / np.linalg.norm(b.dc, axis=1, keepdims=True)
    assert np.abs(np.einsum("md,mdk->mk", t, b.frame)).max() < 1e-9
    assert np.abs(np.einsum("mdk,mdl->mkl", b.frame, b.frame) - np.eye(k)).max() < 1e-9
    # Consecutive frames differ by O(1/m); the last frame wraps to the first as smoothly.
    jumps = np.linalg.norm(np.roll(b.frame, -1, 0) - b.frame, axis=(1, 2))
    assert jumps.max() < 5 * np.median(jumps) + 1e-9


def test_self_touching_cycle_rejected():
    # A back-and-forth stroke in 3-D: the up and down strokes nearly coincide.
    ph = 2 * np.pi * np.arange(1024) / 1024
    pts = np.stack([np.cos(ph), 1e-4 * np.sin(ph), 0.5 * np.cos(ph)], -1)
    coef, _ = cyc.fit_fourier(ph, pts, max_harmonics=3)
    center, scale = fit.normalisation(coef)  # the thin joint is floored at 5 % of the largest range
    coef[0] = 0.0
    with pytest.raises(InputError, match="doubles back"):  # a turn, named as one (tests/test_proximity.py)
        margins.build(coef / scale, n=256)


def _exact_reach(b, i, nu):
    """Brute force: along nu (frame coordinates) from c_i, where another table point gets nearer."""
    d = b.c[None] - b.c[i][:, None]  # [n, M, D]
    p = np.einsum("njd,ndk->njk", d, b.frame[i])
    n2 = np.sum(d * d, -1)
    n2[np.arange(len(i)), i] = np.inf
    h = np.einsum("nk,njk->nj", nu, 2 * p / n2[..., None]).max(1)
    return 1.0 / np.maximum(h, 1e-6)


@pytest.mark.parametrize("shape", ["trefoil3d", "limbs4d"])
def test_directional_reach_matches_brute_force_and_bounds_the_tube(shape):
    b = margins.build(_coef(shape), n=512)
    rng = np.random.default_rng(0)
    i = rng.integers(0, 512, 400)
    nu = rng.standard_normal((400, b.frame.shape[2]))
    nu /= np.linalg.norm(nu, axis=1, keepdims=True)
    # Reaches beyond band / alpha (in size) never set a width: compare up to there.
    far = 0.12 * np.linalg.norm(b.c.max(0) - b.c.min(0)) / 0.45
    r = np.minimum(margins.directional_reach(b.obstacles[i], nu), far)
    exact = np.minimum(_exact_reach(b, i, nu), far)
    # The kept planes are a subset of all: never nearer than the truth; the hull they miss
    # costs at most a few per cent (alpha = 0.45 then keeps margins below half the reach).
    assert np.all(r >= exact * (1 - 1e-6))
    assert np.quantile(r / exact, 0.99) < 1.05 and np.max(r / exact) < 1.11
    # No direction is narrower than the worst one, which the band tables hold.
    assert np.all(r >= np.minimum(b.reach_out[i], far) * (1 - 1e-6))
    # A point at 0.9 x the directional reach still has its own foot as nearest table point.
    x = b.c[i] + 0.9 * np.minimum(r, 1.0)[:, None] * np.einsum("ndk,nk->nd", b.frame[i], nu)
    nearest = np.argmin(np.sum((x[:, None] - b.c[None]) ** 2, -1), 1)
    sep = np.abs(nearest - i)
    assert np.mean(np.minimum(sep, 512 - sep) <= 2) > 0.99


def _rippled_circle(a=0.004, k=36, n=512):
    ph = 2 * np.pi * np.arange(n) / n
    r = 1.0 + a * np.cos(k * ph)
    dr = -a * k * np.sin(k * ph)
    c = np.stack([r * np.cos(ph), r * np.sin(ph)], 1)
    dc = np.stack([dr * np.cos(ph) - r * np.sin(ph), dr * np.sin(ph) + r * np.cos(ph)], 1)
    return c, dc / np.linalg.norm(dc, axis=1, keepdims=True)


def test_a_shallow_ripple_does_not_bound_the_reach():
    # A 0.4 % ripple at 36 cycles per loop (the ringing a truncated series leaves next to a corner): its
    # tangent swings by +-0.14 rad, well under SHALLOW, but its own curvature radius is 0.2 of the circle's.
    c, t = _rippled_circle()
    n_out = np.stack([t[:, 1], -t[:, 0]], 1)
    n_out *= np.sign(np.sum(n_out * c, 1))[:, None]
    plain, judged = margins.reach(c, n_out), margins.reach(c, n_out, t)
    assert plain.min() < 0.3  # the ripple alone would narrow the band outside to a quarter of the radius
    assert np.all(judged > 10.0)  # outside a convex loop: nothing but the wiggle was there
    # Inside, the wiggles would cut the reach to 0.16 of the radius; judged, it stays above 0.6 (the tilted
    # normals of the ripple miss the centre, and meet the medial axis of the rippled loop sooner).
    assert margins.reach(c, -n_out).min() < 0.2 and margins.reach(c, -n_out, t).min() > 0.55


def test_a_sharp_turn_and_a_contact_still_bound_the_reach():
    # A turn sharper than SHALLOW keeps its small reach: the superellipse's corners (turning pi/2 each). The
    # neighbours within SHALLOW of turning are left out there too, so the reach is the curvature radius averaged
    # over that arc (20 % above its minimum here), well under the 1 / alpha = 2.2x that would fold the margins...
    coef = _coef("superellipse", 40)
    ph = 2 * np.pi * np.arange(512) / 512
    c, dc = cyc.evaluate(coef, ph), cyc.evaluate(coef, ph, 1)
    t = dc / np.linalg.norm(dc, axis=1, keepdims=True)
    n_in = -np.stack([t[:, 1], -t[:, 0]], 1) * np.sign(margins.signed_area(c))
    corner = np.argmin(margins.reach(c, n_in))
    assert margins.reach(c, n_in, t)[corner] < 1.5 * margins.reach(c, n_in)[corner]
    # ... and so does the other side of a narrow waist (a contact across the loop, never a wiggle).
    coef = _coef("waist")
    c, dc = cyc.evaluate(coef, ph), cyc.evaluate(coef, ph, 1)
    t = dc / np.linalg.norm(dc, axis=1, keepdims=True)
    n_in = -np.stack([t[:, 1], -t[:, 0]], 1) * np.sign(margins.signed_area(c))
    size = np.linalg.norm(c.max(0) - c.min(0))
    assert margins.reach(c, n_in, t).min() == pytest.approx(margins.reach(c, n_in).min(), rel=0.1)
    assert margins.reach(c, n_in, t).min() < 0.6 * 0.06 * size  # the neck's half-gap (lobes 6 % apart)


@pytest.mark.parametrize("shape", ["trefoil3d", "ellipse"])
def test_the_radial_floor_scales_forward_targets_where_the_tube_is_thin(shape):
    """N-D: where the tube is thinner than ``radial_floor`` of the size, f1's radial targets count offsets
    over that floor (here the band's cap, 0.5 % of the size, is half the 1 % floor everywhere: the base
    margins the samples land on are halfway in); the samples and their velocity targets are unchanged.
    2-D fits are left as they were."""
    import jax

    from cpgjax import demonstration, fit, shapes
    from cpgjax.fit import pipeline, tube

    cf = demonstration.extract_cycle(demonstration.validate(shapes.make_demo(shape, loops=3, noise=0.0, seed=0)), 100.0, shape)
    key = jax.random.PRNGKey(3)
    out = {}
    for floor in (0.0, 0.01):
        cfg = fit.default_config(band=0.005, radial_floor=floor)
        pr = pipeline.prepare(cf.cycle, cfg, shape).problem
        out[floor] = [np.asarray(a) for a in tube.sample(key, pr.tb, 512, cfg, pr.base_radius)]
    (x0, p0, v0), (x1, p1, v1) = out[0.0], out[0.01]
    np.testing.assert_array_equal(x0, x1)
    np.testing.assert_array_equal(v0, v1)
    radius = lambda p: np.linalg.norm(p[:, :2], axis=1)  # noqa: E731 - Hopf: the base margins are circles
    r_cycle = np.sqrt(np.asarray(pr.tb.base_pts)[0, len(pr.tb.base_rho) // 2] @ np.asarray(pr.tb.base_pts)[0, len(pr.tb.base_rho) // 2])
    off0, off1 = radius(p0) - r_cycle, radius(p1) - r_cycle
    if x0.shape[1] == 2:
        np.testing.assert_array_equal(p0, p1)
    else:
        moved = np.abs(off0) > 1e-3
        assert moved.sum() > 200
        np.testing.assert_allclose(off1[moved], 0.5 * off0[moved], rtol=1e-3, atol=1e-5)
        np.testing.assert_allclose(p1[:, 2:], 0.5 * p0[:, 2:], rtol=1e-5, atol=1e-7)


def _margin_flow(w: np.ndarray, tau: np.ndarray, loops: int = 2, sub: int = 8) -> np.ndarray:
    """A point on the margin of a band of half-widths w [M] under the tube flow s' = -s / tau(phi),
    phi' = 1 (rad of phase), from every table phase at once: [start, step] of s / w along the way."""
    m = len(w)
    s = w.astype(float).copy()
    out = []
    for k in range(loops * m * sub):  # Euler on a grid `sub` times finer than the table's
        i = (np.arange(m) + k // sub) % m
        s = s * np.exp(-(2 * np.pi / (m * sub)) / tau[i])
        if (k + 1) % sub == 0:
            out.append(s / w[(np.arange(m) + (k + 1) // sub) % m])
    return np.stack(out, 1)


def test_the_tube_flow_decays_offsets_at_least_as_fast_as_the_band_narrows():
    """The band maps into itself (seed IV.C) only where an offset on the margin decays at least as fast
    as the margin comes in ahead of it. A band that narrows 37-fold within ~0.2 rad (as gait's outer
    margin does before its heel-strike corner, 7.5 % -> 0.2 % of the size) breaks that at the fit's
    tau (0.04 of the period, 0.25 rad): a point on its margin ends up 12 x outside. decay_times shortens
    the decay there, so every margin point stays inside (the factor 1.5 is the margin for the central
    difference, which lags the fall: at 1.0 a point ends 0.2 % outside); where the band narrows slower
    than 1 / tau, tau is kept exactly (the pinned fits' tables, tests/test_fit_pinned.py, are bit for
    bit those of tau alone)."""
    from cpgjax.fit import tube

    m = 512
    phi = 2 * np.pi * np.arange(m) / m
    drop = 0.002 + 0.073 / (1.0 + np.exp((phi - 1.5) / 0.03))  # 7.5 % -> 0.2 % of the size around 1.5 rad
    steep = np.maximum(drop, 0.002 + 0.073 * np.clip((phi - 1.7) / 3.0, 0.0, 1.0))  # then widens back slowly
    tau = 2 * np.pi * 0.04
    plain = tube.decay_times(steep, tau, 0.0)
    assert np.all(plain == tau)
    assert _margin_flow(steep, plain).max() > 10.0  # at tau alone the margin point leaves the band
    short = tube.decay_times(steep, tau, 1.5)
    assert short.min() < 0.2 * tau
    assert _margin_flow(steep, short).max() < 1.0  # 0.975 (narrowing 1.0: 1.002, the central difference lags)
    gentle = 0.05 * (1.0 + 0.5 * np.cos(phi))  # ln w falls at most 0.58 / rad x 1.5 < 1 / tau = 4 / rad
    assert np.all(tube.decay_times(gentle, tau, 1.5) == tau)


def test_samples_on_a_narrowing_margin_get_the_shorter_decay():
    """The tube's samples draw their inward velocity target from the decay-time tables: at gait's
    heel-strike corner (its outer margin narrows 7.5 % -> 0.5 % of the size) the outer samples'
    normal target is w / tau_out, over 4 x the plain tube flow's w / tau; elsewhere it is w / tau."""
    import jax

    from cpgjax import demonstration
    from cpgjax.fit import pipeline, tube

    cf = demonstration.extract_cycle(demonstration.validate(shapes.make_demo("gait", noise=0.005, seed=0)), 100.0, "gait")
    cfg = fit.default_config()
    pr = pipeline.prepare(cf.cycle, cfg, "gait").problem
    tb = pr.tb
    tau = np.float32(2 * np.pi * cfg.tau)
    t_out, t_in = np.asarray(tb.tau_out), np.asarray(tb.tau_in)
    assert t_out.min() < 0.25 * tau and np.mean(t_out == tau) > 0.5 and np.mean(t_in == tau) > 0.5
    key = jax.random.PRNGKey(0)
    x, _, v = (np.asarray(a) for a in tube.sample(key, tb, 4096, cfg, pr.base_radius))
    i = np.asarray(jax.random.randint(jax.random.split(key, 5)[0], (4096,), 0, len(t_out)))  # the samples' table phases
    c, frame, dc = np.asarray(tb.c), np.asarray(tb.frame)[:, :, 0], np.asarray(tb.dc)
    s = np.einsum("nd,nd->n", x - c[i], frame[i])
    assert np.allclose(x, c[i] + s[:, None] * frame[i], atol=1e-6)  # the phases recovered right
    width = np.where(s > 0, np.asarray(tb.w_out)[i], np.asarray(tb.w_in)[i])
    local = np.where(s > 0, t_out[i], t_in[i])
    ok = (np.abs(s) < width) & (np.abs(s) > 1e-5)  # within the margins: the target is -s / tau there
    normal_v = np.einsum("nd,nd->n", v, frame[i]) - np.einsum("nd,nd->n", dc[i], frame[i])  # c' is normal to the frame
    np.testing.assert_allclose(normal_v[ok], -s[ok] / local[ok], rtol=1e-4, atol=1e-6)
    short = ok & (local < 0.25 * tau)
    assert short.sum() > 5 and np.all(np.abs(normal_v[short]) > 4 * np.abs(s[short]) / tau)
