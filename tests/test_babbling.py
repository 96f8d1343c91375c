"""Babbling along a visual path and the inverse model it trains."""
import jax
import numpy as np
import pytest

from cpgjax.errors import InputError
from cpgjax.imitation import babbling as bab
from cpgjax.marionette import env as menv


def _circle(c=(465.0, 180.0), r=30.0, n=60):
    th = np.linspace(0, 2 * np.pi, n, endpoint=False)
    return np.stack([c[0] + r * np.cos(th), c[1] + r * np.sin(th)], axis=1)


def test_resample_closed_spacing():
    p = bab.resample_closed(_circle(), 4.0)
    gaps = np.linalg.norm(np.diff(np.vstack([p, p[:1]]), axis=0), axis=1)
    assert np.all(np.abs(gaps - gaps.mean()) < 0.2) and abs(gaps.mean() - 4.0) < 0.2
    assert bab.path_size(p) == pytest.approx(60.0, abs=0.5)


def test_bad_paths_raise():
    with pytest.raises(InputError):
        bab.resample_closed(np.array([[1.0, 2.0], [np.nan, 3.0], [4.0, 5.0]]), 4.0)
    with pytest.raises(InputError):
        bab.resample_closed(np.zeros((2, 2)), 4.0)


def test_inverse_pairs_skip_slack_settings_and_the_approach():
    """A kept move that reels a slack string in (picture unchanged, command changed) supersedes
    the setting before it; pairs logged on the way to the path are not training pairs either."""
    #                 t:   0        1        2        3 (tried)  4        5        6
    marker = np.array([[0, 0], [0, 0], [0, 0], [1, 0], [1, 0.5], [1, 0.01], [2, 0]], float)[None]
    command = np.array([[5, 5], [5, 6], [5, 9], [6, 9], [7, 9], [6, 12], [7, 12]], float)[None] * 1e-3
    accepted = np.array([[True, True, True, True, False, True, True]])
    goal_index = np.array([[0, 1, 1, 1, 1, 2, 2]])  # one approach goal, then path goals
    n = marker.shape[1]
    log = bab.BabbleLog(command, marker, marker.copy(), goal_index, accepted, np.ones((1, n), bool), np.array([True]),
                        np.array([n]), np.zeros((1, 2)), np.array([1]), np.array([0]), _circle(), bab.BabbleConfig())
    x, y = bab.interesting(log, 0)
    # t0: the approach; t1: reeled on at t2 with no change in the picture; t3: the same at t5.
    assert np.allclose(y * 1e3, [[5, 9], [7, 9], [6, 12], [7, 12]])
    assert np.allclose(x, marker[0, [2, 4, 5, 6]])


@pytest.mark.slow
def test_babbling_small_batch_converges_and_inverse_reprojects():
    env = menv.make()
    cfg = bab.BabbleConfig(batch=4, trials=800)
    log = bab.babble(jax.random.PRNGKey(0), env, _circle(), cfg)
    assert log.command.shape == (4, cfg.start_trials + cfg.trials, 2)
    assert np.isfinite(log.marker).all()
    done = np.flatnonzero(log.done)
    assert len(done) >= 2  # the success rate itself is measured by experiments/fig7_babbling.py
    size = bab.path_size(log.path)
    for b in done:
        # The trail met every path goal: in the end the marker is on the path.
        assert log.goal_index[b, -1] >= log.n_approach[b] + len(log.path) - 1
        inv = bab.fit_inverse(log, puppet_index=b)
        err = np.linalg.norm(bab.reprojection(env, inv, log.path) - log.path, axis=1)
        assert err.mean() <= 0.02 * size


@pytest.mark.slow
def test_babbling_runs_on_mujoco_warp_like_on_jax():
    """The vmapped babbler on MJX's MuJoCo Warp implementation (Warp's CPU backend here):
    some Warp Data fields are per model and must stay unbatched; the log matches the JAX one."""
    pytest.importorskip("warp", reason="mujoco-mjx[warp] is part of the test extra; install it with pip install -e '.[test]'")
    path = _circle()
    cfg = bab.BabbleConfig(batch=2, trials=3, settle_frames=3)
    logs = [bab.babble(jax.random.PRNGKey(0), menv.make(menv.EnvConfig(impl=impl)), path, cfg) for impl in ("jax", "warp")]
    assert logs[1].marker.shape == logs[0].marker.shape and np.isfinite(logs[1].marker).all()
    assert np.abs(logs[1].marker - logs[0].marker).max() < 0.5  # px, with the same moves tried (same keys)
    assert (logs[1].command == logs[0].command).mean() > 0.9
