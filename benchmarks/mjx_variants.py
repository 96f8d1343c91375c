"""MJX settings for the babbling workload, timed side by side on whatever JAX device is present:
puppet-steps/s at one batch size, optionally with a per-scope GPU kernel profile.

A variant is comma-separated KEY=VALUE: it=N (solver iterations, default 2), ls=N (line-search
iterations), solver=newton|cg, mentor=off (the mentor's four strings removed: they hang slack while
babbling), integ=euler, jac=dense|sparse, prec=highest (float32 matmuls at full precision),
unroll=N (substep scan), impl=warp (MJX's MuJoCo Warp implementation: CUDA kernels through
JAX's FFI; an NVIDIA GPU and warp-lang 1.18, which MJX 3.17 pins; not yet timed), chol=small (an unrolled elementwise Cholesky instead of cuSOLVER's batched
one; it replaces jax.scipy.linalg's for the rest of the process, so give those variants last).

    PYTHONPATH=$PWD python benchmarks/mjx_variants.py --variants "base;mentor=off;integ=euler" [--profile] [--c]

``--c`` times the same variants in C MuJoCo (mujoco.rollout, 2 threads) instead. Each variant's
marker paths are saved as $OUT/uv_<variant>.npy (first 256 puppets) to compare physics.
"""
import argparse, collections, glob, json, os, re, sys, tempfile, time
import numpy as np
import jax, jax.numpy as jnp
import mujoco
from mujoco import mjx
sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from cpgjax.marionette import env as menv, puppet  # noqa: E402

# Cholesky factor/solve for tiny matrices as plain elementwise JAX (fuses under vmap).

def small_cho_factor(a, lower=False, **kw):
    n = a.shape[-1]
    L = jnp.zeros_like(a)
    idx = jnp.arange(n)
    for j in range(n):
        if j:
            v = a[..., :, j] - jnp.sum(L[..., :, :j] * L[..., None, j, :j], -1)
        else:
            v = a[..., :, j]
        d = jnp.sqrt(jnp.maximum(v[..., j], 1e-30))
        col = jnp.where(idx >= j, v / d[..., None], 0.0)
        L = L.at[..., :, j].set(col)
    return (L if lower else jnp.swapaxes(L, -1, -2)), lower

def small_cho_solve(c_and_lower, b, **kw):
    c, lower = c_and_lower
    L = c if lower else jnp.swapaxes(c, -1, -2)
    vec = b.ndim == L.ndim - 1
    B = b[..., None] if vec else b
    n = L.shape[-1]
    ys = []
    for i in range(n):
        r = B[..., i, :]
        for k in range(i):
            r = r - L[..., i, k, None] * ys[k]
        ys.append(r / L[..., i, i, None])
    xs = [None] * n
    for i in reversed(range(n)):
        r = ys[i]
        for k in range(i + 1, n):
            r = r - L[..., k, i, None] * xs[k]
        xs[i] = r / L[..., i, i, None]
    x = jnp.stack(xs, -2)
    return x[..., 0] if vec else x


ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
ap.add_argument("--batch", type=int, default=16384)
ap.add_argument("--frames", type=int, default=20)
ap.add_argument("--variants", default="base")
ap.add_argument("--profile", action="store_true")
ap.add_argument("--c", action="store_true")
a = ap.parse_args()

def build(variant):
    opts = dict(kv.split("=") for kv in variant.split(",") if "=" in kv)
    cfg = menv.EnvConfig(iterations=int(opts.get("it", 2)), ls_iterations=int(opts.get("ls", opts.get("it", 2))), solver=opts.get("solver", "newton"))
    path = None
    if opts.get("mentor") == "off":
        spec = mujoco.MjSpec.from_file(str(puppet.ASSET))
        for n in ("m_lelbow", "m_lhand", "m_relbow", "m_rhand"):
            spec.delete(spec.tendon(n))
        path = os.path.join(tempfile.mkdtemp(), "marionette_no_mentor.xml")  # beside nothing: the asset has no includes
        with open(path, "w") as f:
            f.write(spec.to_xml())
    env = menv.make(cfg, path)
    m = env.mj_model
    if opts.get("integ") == "euler":
        m.opt.integrator = mujoco.mjtIntegrator.mjINT_EULER
    if "jac" in opts:
        m.opt.jacobian = {"dense": 0, "sparse": 1}[opts["jac"]]
    if opts.get("warm") == "off":
        m.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_WARMSTART
    if "tol" in opts:
        m.opt.tolerance = float(opts["tol"])
    env = env._replace(model=mjx.put_model(m, impl=opts.get("impl", "jax")), mj_model=m)
    return env, m, opts

WARP_NJMAX = 64  # constraint rows per puppet MuJoCo Warp allocates (string and joint limits: 30 at most)

def leaf_axes(state, impl):
    """vmap axes of a State's leaves (tree_leaves order): 0 everywhere for the JAX implementation;
    for Warp, 0 only on the Data fields MuJoCo Warp keeps per world (the others, e.g. sparsity
    indices, stay unbatched). A flat list, because jax.vmap rejects these axes given as a Data-shaped
    prefix tree (tried with jax 0.10: 'in_axes must be a tree prefix' at data._impl)."""
    paths = [p for p, _ in jax.tree_util.tree_flatten_with_path(state)[0]]
    if impl != "warp":
        return [0] * len(paths)
    from mujoco.mjx._src.types import tree_path_to_attr_str
    from mujoco.mjx.warp import types as wt

    def ax(p):
        if getattr(p[0], "name", None) != "data":
            return 0
        k = tree_path_to_attr_str(p[1:])
        return 0 if wt._BATCH_DIM["Data"].get(k) and (wt._NDIM["Data"].get(k) or 0) > 0 else None
    return [ax(p) for p in paths]

def vmap_state(f, axes, treedef, state_out=True):
    """jax.vmap of f(state, x) over a State whose leaves have the per-leaf axes above."""
    def flat(leaves, x):
        y = f(jax.tree_util.tree_unflatten(treedef, leaves), x)
        return jax.tree_util.tree_leaves(y) if state_out else y
    def g(s, x):
        y = jax.vmap(flat, in_axes=(axes, 0), out_axes=axes if state_out else 0)(jax.tree_util.tree_leaves(s), x)
        return jax.tree_util.tree_unflatten(treedef, y) if state_out else y
    return g

def c_rate(m, env, frames, batch=64, threads=2):
    from mujoco import rollout
    d0 = menv.mj_reset_to(env, np.asarray(env.commands(np.array([0.06, 0.15]))))
    st = np.empty(mujoco.mj_stateSize(m, mujoco.mjtState.mjSTATE_FULLPHYSICS)); mujoco.mj_getState(m, d0, st, mujoco.mjtState.mjSTATE_FULLPHYSICS)
    rng = np.random.default_rng(0)
    tg = np.tile(np.asarray(d0.ctrl), (batch, frames, 1)); tg[:, :, :2] = rng.uniform(env.config.low, env.config.high, (batch, frames, 2))
    ctrl = np.stack([menv.setpoints(env, t, start=d0.ctrl) for t in tg])
    datas = [mujoco.MjData(m) for _ in range(threads)]
    init = np.tile(st, (batch, 1)); rollout.rollout(m, datas, init, ctrl[:, :10], nstep=10)
    best = 1e9
    for _ in range(3):
        t = time.perf_counter(); s, _ = rollout.rollout(m, datas, init, ctrl, nstep=ctrl.shape[1]); best = min(best, time.perf_counter() - t)
    return batch * ctrl.shape[1] / best, bool(np.isfinite(s).all())

for variant in a.variants.split(";"):
    env0, m, opts = build(variant)
    if opts.get("chol") == "small":
        jax.scipy.linalg.cho_factor, jax.scipy.linalg.cho_solve = small_cho_factor, small_cho_solve
    if a.c:
        print(json.dumps({"variant": variant, "c_steps_per_s": c_rate(m, env0, a.frames)}), flush=True)
        continue
    if opts.get("prec") == "highest":
        jax.config.update("jax_default_matmul_precision", "highest")
    else:
        jax.config.update("jax_default_matmul_precision", None)
    model = env0.model
    substeps = env0.substeps
    d0 = menv.mj_reset_to(env0, np.asarray(env0.commands(np.array([0.06, 0.15]))))
    impl = opts.get("impl", "jax")
    data0 = mjx.put_data(m, d0, impl=impl, **({"njmax": WARP_NJMAX} if impl == "warp" else {}))
    b = a.batch
    rng = np.random.default_rng(0)
    targets = np.tile(np.asarray(d0.ctrl, np.float32), (a.frames, b, 1))
    targets[:, :, :2] = rng.uniform(env0.config.low, env0.config.high, (a.frames, b, 2))
    state0 = menv.State(data0, jnp.asarray(d0.ctrl, jnp.float32))
    leaves0, treedef = jax.tree_util.tree_flatten(state0)
    axes = leaf_axes(state0, impl)
    states = jax.tree_util.tree_unflatten(treedef, [x if ax is None else jnp.broadcast_to(x, (b,) + x.shape)
                                                    for ax, x in zip(axes, leaves0)])
    maxd = env0.config.servo_speed * m.opt.timestep
    cam_id = m.camera(puppet.CAMERA).id; site = m.site(puppet.MARKER_SITE).id
    focal = puppet.focal_px(m); W, H = puppet.camera_size(m)
    def step(state, action):
        def sub(c, _):
            d, sp = c
            sp = menv.slew(sp, action, maxd)
            return (mjx.step(model, d.replace(ctrl=sp)), sp), None
        (d, sp), _ = jax.lax.scan(sub, (state.data, state.setpoint), None, length=substeps, unroll=int(opts.get('unroll', 1)))
        return menv.State(d, sp)
    def observe(s):
        d = s.data
        return puppet.project(d.cam_xpos[cam_id], d.cam_xmat[cam_id], d.site_xpos[site], focal, W, H, xp=jnp)
    @jax.jit
    def run(s, tg):
        def frame(s, x):
            s = vmap_state(step, axes, treedef)(s, x)
            return s, vmap_state(lambda s, _: observe(s), axes, treedef, state_out=False)(s, x)
        return jax.lax.scan(frame, s, tg)
    tg = jnp.asarray(targets)
    t = time.perf_counter(); s, uv = run(states, tg); jax.block_until_ready(uv); comp = time.perf_counter() - t
    s, uv = run(states, tg); jax.block_until_ready(uv)
    best = 1e9
    for _ in range(3):
        t = time.perf_counter(); s, uv = run(states, tg); jax.block_until_ready(uv); best = min(best, time.perf_counter() - t)
    steps = b * a.frames * substeps
    uvn = np.asarray(uv)
    rec = {"variant": variant, "batch": b, "steps_per_s": steps / best, "seconds": best, "compile_s": comp, "finite": bool(np.isfinite(uvn).all()), "uv_last_mean": uvn[-1].mean(0).tolist()}
    np.save(f"{os.environ.get('OUT', '/tmp')}/uv_{re.sub('[^a-z0-9]+', '_', variant)}.npy", uvn[:, :256])
    print(json.dumps(rec), flush=True)
    if a.profile:
        hlo = run.lower(states, tg).compile().as_text()
        scope = {}
        for line in hlo.splitlines():
            mm = re.match(r"\s*(?:ROOT )?%?([\w.\-]+) = .*?op_name=\"([^\"]+)\"", line)
            if mm:
                scope[mm.group(1)] = mm.group(2)
        d = tempfile.mkdtemp()
        with jax.profiler.trace(d):
            s, uv = run(states, tg); jax.block_until_ready(uv)
        from jax.profiler import ProfileData
        pd = ProfileData.from_file(glob.glob(d + "/**/*.xplane.pb", recursive=True)[0])
        agg = collections.Counter(); cnt = collections.Counter(); byop = collections.Counter(); total = 0
        for plane in pd.planes:
            if "GPU" not in plane.name and "gpu" not in plane.name:
                continue
            for line in plane.lines:
                if "Stream" not in line.name and "stream" not in line.name:
                    continue
                for e in line.events:
                    st = dict(e.stats)
                    op = st.get("hlo_op", e.name)
                    sc = scope.get(op, "?")
                    key = "/".join(p for p in sc.split("/") if not p.startswith("jit(") and p not in ("while", "body", "vmap()", "closed_call"))
                    key = re.sub(r"\b(while|body|cond|vmap|checkpoint)\b\/?", "", key)
                    agg["/".join(key.split("/")[:4])] += e.duration_ns; cnt["/".join(key.split("/")[:4])] += 1
                    byop[op + " " + e.name[:40]] += e.duration_ns
                    total += e.duration_ns
        print(f"total kernel ms {total/1e6:.1f} over {sum(cnt.values())} kernels; wall {best*1e3:.1f} ms")
        for k, v in agg.most_common(40):
            print(f"  {v/1e6:8.2f} ms {cnt[k]:6d}  {k}")
        for k, v in byop.most_common(25):
            print(f"  op {v/1e6:8.2f} ms  {k}")
