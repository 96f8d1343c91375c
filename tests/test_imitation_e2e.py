"""The whole imitation pipeline, shrunken: a 320x240 camera, short videos,
tiny babbling and a small CPG. Everything the real run writes is checked.

The imitator is filmed for the pipeline's default 4.5 loops: from 3 or 3.5 loops and its start-up,
the cycle extraction of the tracked video found one loop at best, and none for a CPG whose filmed
start landed a little differently (seen when the 4-D fit changed B's phase, and at 3.5 loops in 2-D)."""
import json
import os

import cv2
import numpy as np
import pytest

os.environ.setdefault("MUJOCO_GL", "egl")

from cpgjax import model as model_io  # noqa: E402
from cpgjax.imitation import babbling as bab  # noqa: E402
from cpgjax.imitation import mentor as mt  # noqa: E402
from cpgjax.imitation import pipeline as pl  # noqa: E402
from cpgjax.marionette import puppet  # noqa: E402


def _small_puppet(tmp_path):
    """The puppet filmed at 320x240, its palm stickers sqrt(2) x as wide (the left one's mass kept), so each keeps
    as many pixels as the detector's minimum needs: at half the width a sticker seen at an angle fell under it in
    21-23 % of the both-limbs mentor's frames, against the tracker's limit of 25 % (26-27 % with coarser facets)."""
    xml = open(puppet.ASSET).read().replace('resolution="640 480"', 'resolution="320 240"')
    sticker = 'type="cylinder" size="0.016 0.0015"'
    assert 'resolution="320 240"' in xml and xml.count(sticker) == 2
    left_mass = 600.0 * np.pi * 0.016**2 * 0.003  # the default density (wood) times the sticker's volume
    xml = xml.replace(f'<geom name="marker" {sticker}', f'<geom name="marker" mass="{left_mass:.6g}" {sticker}')
    xml = xml.replace(sticker, 'type="cylinder" size="0.0226 0.0015"')
    p = tmp_path / "small.xml"
    p.write_text(xml)
    return str(p)


def _frames(path):
    cap = cv2.VideoCapture(path)
    n, shape = 0, None
    while True:
        ok, f = cap.read()
        if not ok:
            break
        n, shape = n + 1, f.shape
    cap.release()
    return n, shape


E2E = pytest.mark.xdist_group("e2e")  # one worker runs both: the second reuses the first's compiled babbling, fit and filming
# programs (persistent cache); side by side on the two workers, each compiled them all (93 and 175 s in one run).


@pytest.mark.slow
@E2E
def test_shrunken_pipeline_end_to_end(tmp_path):
    xml = _small_puppet(tmp_path)
    cfg = pl.default_config(
        puppet=xml, colour_samples=5, progress=False,
        babble=bab.BabbleConfig(batch=4, trials=300), inverse_candidates=1, inverse_steps=1000, inverse_width=16,
        motor_loops=4, fit_width=16, fit_steps=1200, imitator_loops=4.5, basin_starts=2, basin_loops=2.0,
    )
    mcfg = mt.default_config(period=3.0, loops=3.5, lead_in=3.0, margin=4.0, max_size=40.0, probe=6)
    out = tmp_path / "out"
    s = pl.demo(str(out), mcfg, cfg)

    for f in ("cpg.npz", "inverse.npz", "report.json", "report.md", "fig8.png", "babbling.png", "mentor.mp4", "imitator.mp4", "side_by_side.mp4"):
        assert (out / f).is_file() and (out / f).stat().st_size > 0, f
    assert not [p for p in os.listdir(out) if p.startswith(".cpgjax-")]  # no temporary leftovers
    n_m, shape_m = _frames(str(out / "mentor.mp4"))
    n_i, shape_i = _frames(str(out / "imitator.mp4"))
    n_s, shape_s = _frames(str(out / "side_by_side.mp4"))
    assert shape_m == shape_i == (240, 320, 3) and shape_s == (240, 640, 3)
    assert n_m == round(3.5 * 3.0 * 20) and n_i >= 4.4 * 3.0 * 20 and n_s == min(n_m, n_i)
    assert cv2.imread(str(out / "fig8.png")) is not None and cv2.imread(str(out / "babbling.png")) is not None

    rep = json.loads((out / "report.json").read_text())
    assert rep["imitator_tracked"]["nrmse"] == pytest.approx(s["imitator_tracked"]["nrmse"])
    m = model_io.load(str(out / "cpg.npz"))
    assert m.dim == 2 and abs(m.period - rep["mentor"]["period_s"]) < 0.1 * rep["mentor"]["period_s"]
    inv = pl.load_inverse(str(out / "inverse.npz"))
    assert np.all(np.isfinite(bab.predict(inv, np.array([[160.0, 90.0]]))))
    # Loose bounds for the shrunken run; the full-size numbers are in the report.
    for k in ("imitator_tracked", "imitator_exact"):
        assert np.isfinite(rep[k]["nrmse"]) and rep[k]["nrmse"] < 0.25, (k, rep[k])
        assert rep[k]["period_error"] < 0.1, (k, rep[k])
    assert rep["babbling"]["finished"] >= 1
    assert rep["basin"]["n"] == 2 and len(rep["basin"]["settle_periods"]) == 2
    md = (out / "report.md").read_text()
    assert "nRMSE" in md and "Settled" in md


@pytest.mark.slow
@E2E
def test_shrunken_both_limbs_end_to_end(tmp_path):
    """``--limbs both``: both palms marked and tracked, each arm babbles on
    its own, one 4-D CPG plays all four servos."""
    xml = _small_puppet(tmp_path)
    cfg = pl.default_config(
        puppet=xml, limbs="both", colour_samples=5, progress=False,
        babble=bab.BabbleConfig(batch=4, trials=300), inverse_candidates=1, inverse_steps=1000, inverse_width=16,
        motor_loops=4, fit_width=16, fit_steps=1200, imitator_loops=4.5, basin_starts=2, basin_loops=2.0,
    )
    mcfg = mt.default_config(period=3.0, loops=3.5, lead_in=3.0, margin=4.0, max_size=40.0, probe=6)
    out = tmp_path / "out"
    s = pl.demo(str(out), mcfg, cfg)

    for f in ("cpg.npz", "inverse.npz", "inverse_right.npz", "report.json", "report.md", "fig8.png", "babbling.png",
              "mentor.mp4", "imitator.mp4", "side_by_side.mp4"):
        assert (out / f).is_file() and (out / f).stat().st_size > 0, f
    assert not [p for p in os.listdir(out) if p.startswith(".cpgjax-")]
    n_m, shape_m = _frames(str(out / "mentor.mp4"))
    n_i, shape_i = _frames(str(out / "imitator.mp4"))
    assert shape_m == shape_i == (240, 320, 3) and n_m == round(3.5 * 3.0 * 20) and n_i >= 4.4 * 3.0 * 20
    fig = cv2.imread(str(out / "fig8.png"))
    bab_png = cv2.imread(str(out / "babbling.png"))
    assert fig is not None and fig.shape[1] > fig.shape[0] * 2  # five panels in the bottom row
    assert bab_png is not None and bab_png.shape[0] > bab_png.shape[1] * 0.6  # one row per arm

    rep = json.loads((out / "report.json").read_text())
    assert rep["limbs"] == ["left", "right"] and set(rep["babbling"]) == {"left", "right"} and set(rep["palms"]) == {"left", "right"}
    m = model_io.load(str(out / "cpg.npz"))
    assert m.dim == 4 and abs(m.period - rep["mentor"]["period_s"]) < 0.1 * rep["mentor"]["period_s"]
    # Each arm's inverse model maps its own palm's side of the image to its own servos.
    left, right = pl.load_inverse(str(out / "inverse.npz")), pl.load_inverse(str(out / "inverse_right.npz"))
    assert left.x_mean[0] > 160 > right.x_mean[0]
    # The palms are mirror images: the right path's centre is the left's mirrored about the image midline.
    sizes = rep["mentor"]["palms"]
    assert abs(sizes["left"]["size_px"] - sizes["right"]["size_px"]) < 0.2 * sizes["left"]["size_px"]
    for k in ("imitator_tracked", "imitator_exact"):
        for r in [rep[k]] + [rep["palms"][p][k] for p in ("left", "right")]:
            assert np.isfinite(r["nrmse"]) and r["nrmse"] < 0.25, (k, r)
            assert r["period_error"] < 0.1, (k, r)
    assert rep["basin"]["n"] == 2 and len(rep["basin"]["settle_periods"]) == 2
    assert rep["imitator_tracked"]["nrmse"] == pytest.approx(s["imitator_tracked"]["nrmse"])
    md = (out / "report.md").read_text()
    assert "right palm: nRMSE" in md and "Babbling, right arm" in md
