"""The network on the command line: `cpgjax couple` writes it, `cpgjax simulate` and `cpgjax check` open a
network file where they open a model (X0 the concatenated unit states), bad input in one line."""
import json

import numpy as np
import pytest

from cpgjax import model as model_io
from cpgjax.cli import main


def _run(capsys, *argv):
    rc = main([str(a) for a in argv])
    cap = capsys.readouterr()
    assert "Traceback" not in cap.err
    return rc, cap.out, cap.err


@pytest.fixture(scope="module")
def net_file(small_model_2d, tmp_path_factory):
    d = tmp_path_factory.mktemp("net")
    m = d / "m.npz"
    model_io.save(str(m), small_model_2d)
    out = d / "net.npz"
    assert main(["couple", str(m), str(m), "--gait", "antiphase", "--out", str(out)]) == 0
    return {"dir": d, "model": m, "net": out}


def test_simulate_and_check_a_network(net_file, small_model_2d, capsys):
    d, net = net_file["dir"], net_file["net"]
    c = np.asarray(small_model_2d.params.center, np.float32)
    x0 = d / "x0.npy"
    np.save(x0, np.concatenate([c, c])[None] + np.float32(0.05))  # both units near their centres: [1, 4]
    traj = d / "traj.npy"
    T = small_model_2d.period
    rc, out, err = _run(capsys, "simulate", net, "--x0", x0, "--duration", 2 * T, "--dt", T / 200, "--out", traj)
    assert rc == 0, err
    q = np.load(traj)
    assert q.shape == (1, 401, 4) and np.all(np.isfinite(q)) and "saved" in out
    np.testing.assert_allclose(q[0, 0], np.load(x0)[0], atol=1e-5)  # row 0 is the start
    rc, out, err = _run(capsys, "check", net, "--json")
    assert rc == 0, err
    rep = json.loads(out)
    # antiphase: the lock holds within the preset's 2 deg target, and each unit keeps its own shape
    assert rep["lock"]["locked"] and rep["lock"]["steady_error_deg"] <= 2.0
    assert len(rep["units"]) == 2 and max(rep["shape_nrmse"]) <= 0.005
    rc, out, err = _run(capsys, "check", net)
    assert rc == 0 and "locked" in out and out.count("unit") >= 2


def test_network_bad_inputs_are_one_line(net_file, capsys):
    d, net = net_file["dir"], net_file["net"]
    x2 = d / "x2.npy"
    np.save(x2, np.zeros((1, 2), np.float32))  # one unit's worth of joints for a 2-unit network
    cases = [
        (["simulate", net, "--x0", x2, "--duration", 1, "--dt", 0.01, "--out", d / "t.npy"], "but the model is 4-D"),
        (["simulate", net, "--x0", x2, "--duration", 1, "--dt", 0.01, "--out", d / "t.npy", "--method", "euler"],
         "a network steps with RK4 only"),
        (["check", net, "--plot", d / "p.png"], "--plot draws a single model"),
    ]
    for argv, message in cases:
        rc, _, err = _run(capsys, *argv)
        assert rc == 2 and err.count("\n") == 1 and message in err, err
    assert not (d / "t.npy").exists() and not (d / "p.png").exists()
    # a model is still a model, and a truncated network is refused as a network, in one line
    bad = d / "truncated.npz"
    bad.write_bytes(net.read_bytes()[:200])
    rc, _, err = _run(capsys, "check", bad)
    assert rc == 2 and err.count("\n") == 1
