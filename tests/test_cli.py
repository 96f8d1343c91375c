"""The CLI end to end in subprocesses: the happy path and every bad input
(one line on stderr, exit status 2, nothing written)."""
import contextlib
import io
import json
import os
import subprocess
import sys

import numpy as np
import pytest

from cpgjax import model as model_io
from cpgjax import shapes

ENV = dict(os.environ, JAX_PLATFORMS="cpu")


def cli(*args, cwd=None):
    p = subprocess.run([sys.executable, "-m", "cpgjax.cli", *map(str, args)], capture_output=True, text=True, env=ENV, cwd=cwd, timeout=300)
    return p.returncode, p.stdout, p.stderr


def cli_inproc(capsys, *args):
    """The same CLI in this process (no interpreter and JAX start-up per call)."""
    from cpgjax.cli import main

    rc = main([str(a) for a in args])
    out, err = capsys.readouterr()
    return rc, out, err


def _one_line_error(rc, err):
    assert rc == 2, err
    lines = [ln for ln in err.strip().splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("cpgjax: error: "), err
    assert "Traceback" not in err


@pytest.fixture(scope="module")
def model_file(tmp_path_factory):
    d = tmp_path_factory.mktemp("cli")
    demo = d / "demo.csv"
    np.savetxt(demo, shapes.make_demo("ellipse", loops=4, seed=0), delimiter=",")
    out = d / "m.npz"
    # `cpgjax fit` in this process (the subprocess tests below pay their own start-up; a fit's is the largest)
    from cpgjax.cli import main

    so = io.StringIO()
    with contextlib.redirect_stdout(so):
        rc = main(["fit", str(demo), "--out", str(out), "--rate", "100", "--steps", "1200", "--width", "16"])
    assert rc == 0
    assert "period" in so.getvalue() and out.exists()
    return out


def test_simulate_shapes(model_file, tmp_path):
    m = model_io.load(str(model_file))
    x0 = np.array([[0.9, 0.0], [0.0, 0.5], [1.2, 0.3]], np.float32)
    np.save(tmp_path / "x0.npy", x0)
    dt = m.period / 200
    rc, so, se = cli("simulate", model_file, "--x0", tmp_path / "x0.npy", "--duration", m.period * 2, "--dt", dt, "--out", tmp_path / "t.npy")
    assert rc == 0, se
    traj = np.load(tmp_path / "t.npy")
    assert traj.shape == (3, 401, 2)
    assert np.array_equal(traj[:, 0], x0) and np.all(np.isfinite(traj))


@pytest.mark.slow  # 6-7 s: in the full suite, so the fast lane stays near 3 minutes on a fresh machine
def test_check_json(model_file, tmp_path):
    rc, so, se = cli("check", model_file, "--json", "--grid", 12, "--plot", tmp_path / "p.png")
    assert rc == 0, se
    rep = json.loads(so)
    for k in ("orbital_nrmse", "hausdorff", "period", "basin", "recovery", "floquet_multipliers", "contraction_rate"):
        assert k in rep
    assert (tmp_path / "p.png").stat().st_size > 10_000


def _bad_demo(tmp_path, kind):
    demo = shapes.make_demo("ellipse", seed=0)
    if kind == "missing":
        return tmp_path / "missing.npy"
    path = tmp_path / ("d.txt" if kind == "ext" else "d.npy")
    if kind == "ext":
        np.savetxt(path, demo)
    elif kind == "one_d":
        np.save(path, demo[:, 0])
    elif kind == "d1":
        np.save(path, demo[:, :1])
    elif kind == "nan":
        demo[5, 0] = np.inf
        np.save(path, demo)
    elif kind == "constant":
        np.save(path, np.zeros((300, 3)))
    elif kind == "short":
        np.save(path, shapes.make_demo("ellipse", loops=1.2, transient=0, seed=0))
    elif kind == "crossing":
        np.save(path, shapes.make_demo(lambda ph: np.stack([np.sin(ph), np.sin(2 * ph) / 2], -1), seed=0))
    return path


@pytest.mark.parametrize("kind", ["missing", "ext", "one_d", "d1", "nan", "constant", "short", "crossing"])
def test_fit_bad_input(tmp_path, capsys, kind):
    out = tmp_path / "out.npz"
    rc, so, se = cli_inproc(capsys, "fit", _bad_demo(tmp_path, kind), "--out", out)
    _one_line_error(rc, se)
    assert not out.exists()
    if kind == "crossing":
        assert "crosses itself" in se


def test_fit_bad_options(tmp_path, capsys):
    demo = _bad_demo(tmp_path, "x")
    np.save(demo, shapes.make_demo("ellipse", seed=0))
    for extra in (["--rate", "-5"], ["--rate", "abc"], ["--base", "duffing"]):
        rc, so, se = cli_inproc(capsys, "fit", demo, "--out", tmp_path / "o.npz", *extra)
        _one_line_error(rc, se)
    rc, so, se = cli_inproc(capsys, "fit", demo, "--out", tmp_path / "no" / "such" / "dir.npz")
    _one_line_error(rc, se)
    assert not (tmp_path / "o.npz").exists()


def test_bad_model_files(tmp_path, capsys):
    (tmp_path / "corrupt.npz").write_bytes(b"PK\x03\x04 broken")
    np.save(tmp_path / "x0.npy", np.zeros((1, 2)))
    rc, so, se = cli("check", tmp_path / "corrupt.npz")  # one real process: the exit status itself
    _one_line_error(rc, se)
    for bad in ("corrupt.npz", "missing.npz"):
        rc, so, se = cli_inproc(capsys, "check", tmp_path / bad)
        _one_line_error(rc, se)
        rc, so, se = cli_inproc(capsys, "simulate", tmp_path / bad, "--x0", tmp_path / "x0.npy", "--duration", 1, "--dt", 0.01, "--out", tmp_path / "t.npy")
        _one_line_error(rc, se)
    assert not (tmp_path / "t.npy").exists()


def test_x0_dimension_mismatch(model_file, tmp_path, capsys):
    np.save(tmp_path / "x0.npy", np.zeros((4, 3)))
    rc, so, se = cli_inproc(capsys, "simulate", model_file, "--x0", tmp_path / "x0.npy", "--duration", 1, "--dt", 0.01, "--out", tmp_path / "t.npy")
    _one_line_error(rc, se)
    assert "D = 3" in se and not (tmp_path / "t.npy").exists()
    np.save(tmp_path / "x0.npy", np.array([[np.nan, 0.0]]))
    rc, so, se = cli_inproc(capsys, "simulate", model_file, "--x0", tmp_path / "x0.npy", "--duration", 1, "--dt", 0.01, "--out", tmp_path / "t.npy")
    _one_line_error(rc, se)
    rc, so, se = cli_inproc(capsys, "simulate", model_file, "--x0", tmp_path / "x0.npy", "--duration", -1, "--dt", 0.01, "--out", tmp_path / "t.npy")
    _one_line_error(rc, se)
