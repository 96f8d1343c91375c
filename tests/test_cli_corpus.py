"""Every command over a corpus of malformed inputs: one line on stderr and exit 2, or correct output;
never a traceback; nothing the user had is changed (every file in the folder is hashed before and after).

The corpus is built here from a valid toy model (tampered copies) and small hand-made files.
"""
from __future__ import annotations

import hashlib
import json
import os
import resource
import stat
import sys
import zipfile

import numpy as np
import pytest

from cpgjax import model as model_io
from cpgjax import oscillators
from cpgjax.basin import testing
from cpgjax.cli import main
from tests.oscillator_sources import user_oscillator

# A user's oscillator that leaves a mark when its code runs: opening a model must not run it.
# Reuses a built-in's name on purpose; loading it leaves a mark, so a test sees whether it ran.
EVIL = user_oscillator("hopf", before='import os\nopen(os.environ["CPGJAX_TEST_MARK"], "a").write("ran\\n")')


def run(capsys, *argv):
    try:
        rc = main([str(a) for a in argv])
    except SystemExit as e:  # argparse: usage errors and --version
        rc = e.code
    out, err = capsys.readouterr()
    return rc, out, err


def one_line_error(rc, err):
    lines = [ln for ln in err.strip().splitlines() if ln.strip()]
    assert rc == 2, err
    assert len(lines) == 1 and ": error: " in lines[0], err
    return lines[0]


def snapshot(folder):
    """Every file below folder: (is-link, link target, mode, sha256 of content)."""
    snap = {}
    for root, dirs, names in os.walk(folder):
        for n in names + [d for d in dirs if os.path.islink(os.path.join(root, d))]:
            p = os.path.join(root, n)
            st = os.lstat(p)
            if os.path.islink(p):
                snap[p] = ("link", os.readlink(p))
            else:
                snap[p] = ("file", stat.S_IMODE(st.st_mode), hashlib.sha256(open(p, "rb").read()).hexdigest())
    return snap


def _tamper(src, dst, drop=(), replace=None, meta=None):
    """Copy a model archive, dropping or replacing members; meta(dict) -> dict edits meta.json."""
    with np.load(src, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    for k in drop:
        arrays.pop(k)
    for k, v in (replace or {}).items():
        arrays[k] = v
    if meta is not None:
        m = meta(json.loads(bytes(arrays["meta.json"]).decode()))
        arrays["meta.json"] = np.frombuffer(json.dumps(m).encode(), np.uint8)
    with open(dst, "wb") as f:
        np.savez(f, **arrays)


@pytest.fixture
def corpus(tmp_path, monkeypatch):
    monkeypatch.setenv("CPGJAX_CONFIG_DIR", str(tmp_path / "config"))
    monkeypatch.setenv("CPGJAX_TEST_MARK", str(tmp_path / "config" / "MARK"))
    (tmp_path / "config").mkdir()
    d = tmp_path / "user"
    d.mkdir()
    good = d / "good.npz"
    model_io.save(str(good), testing.circle_model(2, width=16))
    good3 = d / "good3.npz"
    model_io.save(str(good3), testing.circle_model(3, width=16))
    np.save(d / "x0.npy", np.array([[1.0, 0.0]], np.float32))
    bad = {
        "no_omega": dict(drop=["params/omega"]),
        "center_shape": dict(replace={"params/center": np.zeros(5, np.float32)}),
        "omega_vector": dict(replace={"params/omega": np.ones(3, np.float32)}),
        "nan_weight": dict(replace={"forward/Dense_0/kernel": np.full((2, 16), np.nan, np.float32)}),
        "broken_chain": dict(replace={"backward/Dense_1/kernel": np.zeros((7, 16), np.float32)}),
        "string_array": dict(replace={"cycle/coef": np.array(["a", "b"])}),
        "period_null": dict(meta=lambda m: {**m, "period": None}),
        "period_zero": dict(meta=lambda m: {**m, "period": 0}),
        "dim_string": dict(meta=lambda m: {**m, "dim": "2"}),
        "extra_base_params": dict(meta=lambda m: {**m, "base_params": {**m["base_params"], "sigma": 2.0}}),
        "base_params_list": dict(meta=lambda m: {**m, "base_params": [1, 2]}),
        "meta_list": dict(meta=lambda m: [m]),
        "version_2": dict(meta=lambda m: {**m, "version": 2}),
        "version_string": dict(meta=lambda m: {**m, "version": "1"}),
        "info_list": dict(meta=lambda m: {**m, "info": [1]}),
        "base_number": dict(meta=lambda m: {**m, "base": 7}),
        "base_unknown_name": dict(meta=lambda m: {**m, "base": "duffing"}),
    }
    for name, kw in bad.items():
        _tamper(good, d / f"{name}.npz", **kw)
    evil = d / "evil_osc.py"
    evil.write_text(EVIL)
    _tamper(good, d / "base_path.npz", meta=lambda m: {**m, "base": str(evil)})
    digest = oscillators.sha256(EVIL)
    _tamper(good, d / "base_untrusted.npz",
            meta=lambda m: {**m, "base": {"name": "hopf", "file": "evil_osc.py", "sha256": digest, "source": EVIL},
                            "base_params": {"omega": 1.0}})
    (d / "random.npz").write_bytes(os.urandom(2000))
    (d / "random.npy").write_bytes(os.urandom(2000))
    with zipfile.ZipFile(d / "empty_zip.npz", "w"):
        pass
    (d / "meta_garbage.npz").write_bytes(b"")
    with open(d / "meta_garbage.npz", "wb") as f:
        np.savez(f, **{"meta.json": np.frombuffer(b"\xff\xfe not json", np.uint8)})
    (d / "folder.npz").mkdir()
    return d


MALFORMED = ["version_string", "no_omega", "center_shape", "omega_vector", "nan_weight", "broken_chain", "string_array", "period_null",
             "period_zero", "dim_string", "extra_base_params", "base_params_list", "meta_list", "version_2", "info_list",
             "base_number", "base_unknown_name", "base_path", "base_untrusted", "random", "empty_zip", "meta_garbage", "folder"]


@pytest.mark.parametrize("name", MALFORMED)
def test_malformed_models_one_line(corpus, capsys, name):
    path = corpus / f"{name}.npz"
    before = snapshot(corpus)
    for argv in (["check", path], ["simulate", path, "--x0", corpus / "x0.npy", "--duration", 1, "--dt", 0.01,
                                   "--out", corpus / "t.npy"], ["basin", path, "--grid", 8, "--no-progress"]):
        rc, out, err = run(capsys, *argv)
        line = one_line_error(rc, err)
        assert "refit" in line or "--base" in line or "folder" in line or "not a cpgjax model" in line, line
    assert snapshot(corpus) == before
    assert not os.path.exists(os.environ["CPGJAX_TEST_MARK"]), "opening a model ran the oscillator's code"


def test_npy_given_as_model(corpus, capsys):
    rc, _, err = run(capsys, "check", corpus / "x0.npy")
    assert "a .npy array, not a model" in one_line_error(rc, err)


def test_version_message_says_which(corpus, capsys):
    rc, _, err = run(capsys, "check", corpus / "version_2.npz")
    line = one_line_error(rc, err)
    assert "version 2" in line and "reads only version 1" in line
    rc, _, err = run(capsys, "check", corpus / "version_string.npz")
    assert "malformed version field ('1', not the number 1)" in one_line_error(rc, err)


def test_untrusted_oscillator_named_not_run(corpus, capsys):
    rc, _, err = run(capsys, "check", corpus / "base_untrusted.npz")
    line = one_line_error(rc, err)
    assert "would run code" in line and "trust-base" in line and oscillators.sha256(EVIL)[:12] in line


def _clear_user_modules():
    for k in [k for k in sys.modules if k.startswith("cpgjax_user_osc_")]:
        del sys.modules[k]


def test_custom_base_by_content(corpus, capsys, tmp_path, monkeypatch):
    """A model stores its user's oscillator by hash: --base FILE (checked) or trust-base opens it, from any folder."""
    mark = os.environ["CPGJAX_TEST_MARK"]
    evil = corpus / "evil_osc.py"
    _clear_user_modules()
    # --base with the right file: runs it (the user asked), then simulates.
    rc, out, err = run(capsys, "simulate", corpus / "base_untrusted.npz", "--base", evil, "--x0", corpus / "x0.npy",
                       "--duration", 0.1, "--dt", 0.01, "--out", corpus / "t.npy")
    assert rc == 0, err
    assert os.path.exists(mark) and np.load(corpus / "t.npy").shape == (1, 11, 2)
    os.unlink(mark)
    # The user's file changed since: refused, hash named.
    other = tmp_path / "changed.py"
    other.write_text(EVIL + "\n# edited\n")
    rc, _, err = run(capsys, "check", corpus / "base_untrusted.npz", "--base", other)
    assert "is not the oscillator" in one_line_error(rc, err)
    # Trusted once: opens from another folder, without --base.
    rc, out, err = run(capsys, "trust-base", evil)
    assert rc == 0 and "trusted" in out
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    _clear_user_modules()
    m = model_io.load(str(corpus / "base_untrusted.npz"))
    assert m.base_name == "hopf" and m.params.base.name == "hopf"
    # ... but a user's oscillator that calls itself "hopf" is not the built-in: no Hopf kernel runs for it.
    assert oscillators.builtin_name(m.params.base) is None
    assert oscillators.builtin_name(oscillators.get("hopf")) == "hopf"
    # A tampered trusted copy is no longer trusted.
    trusted = os.path.join(oscillators.trust_dir(), oscillators.sha256(EVIL) + ".py")
    with open(trusted, "a") as f:
        f.write("# tampered\n")
    _clear_user_modules()
    rc, _, err = run(capsys, "check", corpus / "base_untrusted.npz")
    assert "would run code" in one_line_error(rc, err)


@pytest.mark.parametrize("src,msg", [
    ("raise RuntimeError('boom')\n", "raised RuntimeError when loaded: boom"),
    ("def f(:\n", "syntax error at line 1"),
    ("OSCILLATOR = 3\n", "defines no OSCILLATOR"),
    ("from cpgjax.oscillators.base import Oscillator\nOSCILLATOR = Oscillator('x', lambda: None, None, None, None)\n",
     "does not follow the Oscillator contract"),
])
def test_bad_oscillator_files(corpus, capsys, tmp_path, src, msg):
    f = tmp_path / "osc.py"
    f.write_text(src)
    np.save(corpus / "demo.npy", np.stack([np.cos(np.linspace(0, 30, 900)), np.sin(np.linspace(0, 30, 900))], 1))
    before = snapshot(corpus)
    rc, _, err = run(capsys, "fit", corpus / "demo.npy", "--out", corpus / "m.npz", "--base", f)
    assert msg in one_line_error(rc, err)
    assert snapshot(corpus) == before


def test_outputs_checked_before_work(corpus, capsys):
    """Bad --out / --plot paths are refused before any fit or sweep, and nothing is written."""
    np.save(corpus / "demo.npy", np.stack([np.cos(np.linspace(0, 30, 900)), np.sin(np.linspace(0, 30, 900))], 1))
    x0 = corpus / "x0.npy"
    (corpus / "link_to_x0.npy").symlink_to(x0)
    before = snapshot(corpus)
    sim = ["simulate", corpus / "good.npz", "--x0", x0, "--duration", 0.1, "--dt", 0.01]
    cases = [
        (["fit", corpus / "demo.npy", "--out", corpus / "demo.npy"], "must end in .npz"),
        (["fit", corpus / "demo.npy", "--out", ""], "path is empty"),
        (["fit", corpus / "demo.npy", "--out", "/proc/x.npz"], "takes no new files"),
        (["fit", corpus / "demo.npy", "--out", corpus / "nowhere" / "m.npz"], "does not exist"),
        (["fit", corpus / "demo.npy", "--out", corpus / "folder.npz"], "it is a folder"),
        (sim + ["--out", corpus / "good.npz"], "must end in .npy"),
        (sim + ["--out", x0], "is the input"),
        (sim + ["--out", corpus / "link_to_x0.npy"], "is the input"),
        (["check", corpus / "good.npz", "--plot", corpus / "x.xyz"], "must end in .png"),
        (["check", corpus / "good.npz", "--plot", corpus / "nowhere" / "x.png"], "does not exist"),
        (["basin", corpus / "good.npz", "--plot", corpus / "x.xyz"], "must end in .png"),
        (["basin", corpus / "good.npz", "--plot", ""], "path is empty"),
    ]
    for argv, msg in cases:
        rc, _, err = run(capsys, *argv)
        assert msg in one_line_error(rc, err), (argv, err)
    assert snapshot(corpus) == before


def test_output_through_symlink_keeps_mode(corpus, capsys):
    """A symlinked --out is written through to its target (the link stays); an existing file keeps its mode,
    a new one gets the umask."""
    target = corpus / "traj_target.npy"
    target.write_bytes(b"old")
    os.chmod(target, 0o640)
    (corpus / "traj.npy").symlink_to(target)
    sim = ["simulate", corpus / "good.npz", "--x0", corpus / "x0.npy", "--duration", 0.1, "--dt", 0.01, "--out"]
    rc, _, err = run(capsys, *sim, corpus / "traj.npy")
    assert rc == 0, err
    assert os.path.islink(corpus / "traj.npy") and np.load(target).shape == (1, 11, 2)
    assert stat.S_IMODE(os.stat(target).st_mode) == 0o640
    old = os.umask(0o027)
    try:
        rc, _, err = run(capsys, *sim, corpus / "new.npy")
    finally:
        os.umask(old)
    assert rc == 0, err
    assert stat.S_IMODE(os.stat(corpus / "new.npy").st_mode) == 0o640
    assert not [n for n in os.listdir(corpus) if n.startswith(".cpgjax-")]  # no temporary file left


def test_seeds_are_32_bit(corpus, capsys):
    for seed in ("4294967296", "-1", "1e23", "abc"):
        rc, _, err = run(capsys, "basin", corpus / "good.npz", "--seed", seed)
        assert "--seed" in one_line_error(rc, err)


def test_memory_bounded(corpus, capsys):
    """Sweeps that would not fit the memory budget are refused before anything is allocated."""
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    for argv in (["basin", corpus / "good.npz", "--grid", 16384], ["basin", corpus / "good.npz", "--grid", 65536],
                 ["basin", corpus / "good.npz", "--grid", 4096, "--memory", "64M"],
                 ["basin", corpus / "good3.npz", "--starts", 2_000_000_000]):
        rc, _, err = run(capsys, *argv)
        assert "over the budget" in one_line_error(rc, err)
    rc, _, err = run(capsys, "check", corpus / "good.npz", "--grid", 65536)
    assert "--grid must be" in one_line_error(rc, err)
    rc, _, err = run(capsys, "basin", corpus / "good.npz", "--memory", "lots")
    assert "--memory" in one_line_error(rc, err)
    # ru_maxrss is in KiB: the refusals allocated nothing near the sweeps' sizes (16384^2 starts would be 28 GiB).
    assert resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - rss0 < 300 * 1024


def test_simulate_step_limits(corpus, capsys):
    sim = ["simulate", corpus / "good.npz", "--x0", corpus / "x0.npy", "--out", corpus / "t.npy"]
    rc, _, err = run(capsys, *sim, "--duration", "1e300", "--dt", "0.01")
    assert "steps per start" in one_line_error(rc, err)
    rc, _, err = run(capsys, *sim, "--duration", "1", "--dt", "1e-300")
    assert "would not move" in one_line_error(rc, err)
    assert not (corpus / "t.npy").exists()


def test_strict_json():
    from cpgjax.cli_args import dump_json

    text = dump_json({"a": float("inf"), "b": [float("nan"), 1.0], "c": {"d": -float("inf")}})
    assert json.loads(text, parse_constant=lambda c: pytest.fail(f"non-strict JSON token {c}")) == \
        {"a": None, "b": [None, 1.0], "c": {"d": None}}


def test_version(capsys):
    rc, out, _ = run(capsys, "--version")
    assert rc == 0 and out.startswith("cpgjax ")


def test_usage_errors_are_one_line(capsys):
    for argv in ([], ["bogus"], ["fit"], ["basin", "m.npz", "--grid", "x"]):
        rc, _, err = run(capsys, *argv)
        one_line_error(rc, err)


def test_time_column_rate(corpus, capsys):
    """A time column sets the rate; an explicit --rate that disagrees with it is refused before any fit."""
    from cpgjax import demonstration
    from cpgjax.commands import demo_rate

    t = np.arange(600) / 50.0
    path = corpus / "timed.csv"
    with open(path, "w") as f:
        f.write("t,x,y\n")
        np.savetxt(f, np.column_stack([t, np.cos(2 * np.pi * t / 2), np.sin(2 * np.pi * t / 2)]), delimiter=",")
    rec = demonstration.read(str(path))
    assert rec.data.shape == (600, 2) and abs(demo_rate(rec, None, str(path)) - 50.0) < 1e-9
    assert demo_rate(rec, "50.2", str(path)) == 50.2  # within 1 %
    before = snapshot(corpus)
    rc, _, err = run(capsys, "fit", path, "--out", corpus / "m.npz", "--rate", 100)
    assert "disagrees with the time column" in one_line_error(rc, err)
    assert snapshot(corpus) == before


def test_every_command_over_bad_inputs(corpus, capsys, tmp_path):
    """Each command, fed missing, empty, random-byte, wrong-kind and folder inputs: one line, exit 2, nothing changed."""
    junk = corpus / "junk.bin"
    junk.write_bytes(os.urandom(3000))
    (corpus / "empty.csv").write_text("")
    (corpus / "video.mp4").write_bytes(os.urandom(3000))
    (corpus / "osc.py").write_text("x = 1\n")
    (corpus / "cal.toml").write_bytes("[servo]\nname = 'caf\xe9'\n".encode("latin-1"))
    np.save(corpus / "demo.npy", np.stack([np.cos(np.linspace(0, 30, 900)), np.sin(np.linspace(0, 30, 900))], 1))
    missing, folder, good, x0 = corpus / "missing.npz", corpus / "folder.npz", corpus / "good.npz", corpus / "x0.npy"
    out = ["--out", corpus / "out.npz"]
    cases = [
        ["fit", missing, *out], ["fit", junk, *out], ["fit", corpus / "empty.csv", *out], ["fit", folder, *out],
        ["fit", corpus / "demo.npy", *out, "--rate", "-3"], ["fit", corpus / "demo.npy", *out, "--base", corpus / "osc.py"],
        ["fit", corpus / "demo.npy", *out, "--width", "2"],
        ["simulate", good, "--x0", junk, "--duration", 1, "--dt", 0.01, "--out", corpus / "t.npy"],
        ["simulate", good, "--x0", x0, "--duration", "inf", "--dt", 0.01, "--out", corpus / "t.npy"],
        ["simulate", good, "--x0", x0, "--duration", 1, "--dt", "nan", "--out", corpus / "t.npy"],
        ["check", missing], ["check", junk], ["check", good, "--grid", 2],
        ["basin", missing], ["basin", good, "--tube", "-1"], ["basin", good, "--chunk", 0], ["basin", good, "--dt", "0"],
        ["trust-base", missing], ["trust-base", corpus / "osc.py"],
        ["calibrate"], ["calibrate", "--template", good], ["calibrate", "--template", junk, "--out", corpus / "c.toml"],
        ["stream", good, "--device", "nowhere", "--calibration", corpus / "cal.toml"],
        ["stream", good, "--device", "maestro:/dev/nonexistent", "--calibration", corpus / "cal.toml", "--dry-run"],
        ["stream", good, "--device", "maestro:/dev/null", "--calibration", missing, "--dry-run"],
        ["imitate", missing, "--out", tmp_path / "im"], ["imitate", corpus / "video.mp4", "--out", corpus / "good.npz"],
        ["mentor", "--out", corpus / "m.avi"], ["mentor", "--out", tmp_path / "nowhere" / "m.mp4"],
        ["mentor", "--out", corpus / "m.mp4", "--path", junk], ["mentor", "--out", corpus / "m.mp4", "--period", "-1"],
        ["demo", "--out", corpus / "good.npz"],
        ["couple", missing, good, *out], ["couple", junk, good, *out], ["couple", folder, good, *out],
        ["couple", good, good, "--gait", "trot", *out], ["couple", good, good, "--out", good],
        ["couple", good, good, "--biases", junk, *out],
    ]
    before = snapshot(corpus)
    for argv in cases:
        rc, _, err = run(capsys, *argv)
        one_line_error(rc, err)
        assert snapshot(corpus) == before, argv
