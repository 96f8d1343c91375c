"""The network file (round trip bit for bit, every malformed file one line) and ``cpgjax couple``'s parser."""
import argparse
import json

import numpy as np
import pytest

from cpgjax import model as model_io
from cpgjax import network
from cpgjax.errors import InputError
from cpgjax.network import cli as net_cli
from cpgjax.network import io as net_io


@pytest.fixture(scope="module")
def pair(small_model_2d):
    net = network.couple([small_model_2d, small_model_2d], "antiphase", names=("left", "right"))
    return net._replace(params=network.modulate(net.params, amplitude=[1.0, 1.2]))


@pytest.fixture(scope="module")
def saved(pair, tmp_path_factory):
    path = str(tmp_path_factory.mktemp("net") / "pair.npz")
    network.save(path, pair)
    return path


def test_round_trip_bit_for_bit(pair, saved):
    net = network.load(saved)
    assert net.names == pair.names and net.dims == pair.dims
    s = network.init(pair.params)
    _, a = network.run(pair.params, s, 100, pair.period / 200)
    _, b = network.run(net.params, network.init(net.params), 100, pair.period / 200)
    assert np.array_equal(a.q, b.q) and np.array_equal(a.theta, b.theta)
    assert np.array_equal(np.asarray(net.params.amplitude), np.float32([1.0, 1.2]))


def _rewrite(src, dst, drop=(), **arrays):
    with np.load(src) as z:
        data = {k: z[k] for k in z.files if k not in drop}
    data.update(arrays)
    np.savez(dst, **data)


def _meta(src, **changes):
    with np.load(src) as z:
        meta = json.loads(bytes(z["meta.json"]).decode())
    meta.update(changes)
    return np.frombuffer(json.dumps(meta).encode(), np.uint8)


@pytest.mark.parametrize("case, message", [
    ("missing", "does not exist"),
    ("model", "a single model"),
    ("no_weights", "no network/weights"),
    ("negative", "negative coupling weights"),
    ("inconsistent", "unusable bias matrix"),
    ("nan", "non-finite values in network/omega"),
    ("shape", "network/origin of shape"),
    ("version", "format version 7"),
    ("names", "malformed unit names"),
    ("unit", r"unit 1 \(right\)' is incomplete \(no params/omega\)"),
])
def test_malformed_files_are_one_line(saved, small_model_2d, tmp_path, case, message):
    bad = str(tmp_path / "bad.npz")
    if case == "missing":
        bad = str(tmp_path / "nothing.npz")
    elif case == "model":
        model_io.save(bad, small_model_2d)
    elif case == "no_weights":
        _rewrite(saved, bad, drop=("network/weights",))
    elif case == "negative":
        _rewrite(saved, bad, **{"network/weights": -np.ones((2, 2), np.float32)})
    elif case == "inconsistent":
        _rewrite(saved, bad, **{"network/biases": np.array([[0, 1], [1, 0]], np.float32)})
    elif case == "nan":
        _rewrite(saved, bad, **{"network/omega": np.array([np.nan, 1], np.float32)})
    elif case == "shape":
        _rewrite(saved, bad, **{"network/origin": np.zeros(3, np.float32)})
    elif case == "version":
        _rewrite(saved, bad, **{"meta.json": _meta(saved, version=7)})
    elif case == "names":
        _rewrite(saved, bad, **{"meta.json": _meta(saved, names=["a", "a"])})
    elif case == "unit":
        _rewrite(saved, bad, drop=("unit1/params/omega",))
    with pytest.raises(InputError, match=message) as e:
        network.load(bad)
    assert "\n" not in str(e.value)


def _parser():
    ap = argparse.ArgumentParser(prog="cpgjax")
    net_cli.register(ap.add_subparsers(dest="command"))
    return ap


def test_couple_command(small_model_2d, tmp_path, capsys):
    m = str(tmp_path / "m.npz")
    model_io.save(m, small_model_2d)
    out = str(tmp_path / "net.npz")
    args = _parser().parse_args(["couple", m, m, "--lags", "0,0.25", "--names", "a,b", "--out", out])
    assert args.func(args) == 0
    assert "coupled 2 units" in capsys.readouterr().out
    net = net_io.load(out)
    assert net.names == ("a", "b") and np.isclose(float(net.params.biases[0, 1]), -np.pi / 2, atol=1e-6)
    for argv, message in ((["couple", m, m, "--gait", "trot", "--out", out], "is for 4 units"),
                          (["couple", m, m, "--lags", "0,x", "--out", out], "comma-separated"),
                          (["couple", m, m, "--out", m], "is the input"),
                          (["couple", m, m, "--weight", "-1", "--out", out], "--weight"),
                          (["couple", m, m, "--biases", str(tmp_path / "none.npy"), "--out", out], "does not exist")):
        a = _parser().parse_args(argv)
        with pytest.raises(InputError, match=message):
            a.func(a)


def test_phase_methods_survive_the_file(small_model_2d, tmp_path):
    net = network.couple([small_model_2d] * 2, "antiphase", phase=["angle", "nearest"])
    path = str(tmp_path / "mixed.npz")
    network.save(path, net)
    back = network.load(path)
    assert [net_io.phase_method(u) for u in back.params.units] == ["angle", "nearest"]
