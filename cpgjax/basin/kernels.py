"""The fused sweep as one Pallas kernel (Triton lowering on GPU).

Each program owns ``block`` starts. It loads the (folded) map weights once,
keeps its starts' states in registers as D vectors of ``block`` lanes, and
runs every step and every checkpoint of the sweep before writing anything
back: per step, memory sees nothing; per sweep, it sees the starts once in
and once out. The hidden GEMMs ([block, w] x [w, w]) go to ``jnp.dot``; the
D-wide first and last layers are broadcast multiply-adds and row reductions
(too thin for a matrix unit).

Precision of the hidden GEMMs (``precision``):

- ``"f16x3"`` (the default, ``DEFAULT_PRECISION``): three fp16 tensor-core products with float32 accumulation, the
  same split as tf32x3 (fp16 and TF32 both keep 11 significant bits) at twice
  its tensor-core rate: each hidden kernel is scaled by a power of two into
  fp16's range and split once per sweep into a high part and a low part
  (scaled by 2^11, so it stays normal), the activations (tanh outputs, |h| <= 1)
  likewise in the kernel; hi*hi + 2^-11 (hi*lo + lo*hi), then the power of two
  back. Half the shared memory of tf32x3 (so width 128 fits). In interpret mode the
  same fp16 products run on the CPU;
- ``"tf32x3"``: three TF32 tensor-core products per GEMM
  (hi*hi + hi*lo + lo*hi), about float32 accuracy at tensor-core speed;
- ``"highest"``: IEEE float32 FMAs (CUDA cores on GPU); interpret mode runs
  the TF32 forms at this precision, since the CPU has no TF32;
- ``"tf32x3split"``: the same three TF32 products, written out: the weights
  are split into TF32 high and low parts once per sweep (not per step) and the
  activations by a round-and-mask in the kernel;
- ``"tf32"``: one TF32 product (about 1e-3 relative error; a speed bound, not
  float32 accuracy).

``tanh``: ``"libdevice"`` (``jnp.tanh``), ``"rational"`` (``fused.tanh_f32``,
multiply-adds and one division), ``"exp"`` (1 - 2/(exp(2x) + 1), one exp and
one IEEE division), ``"mufu"`` (the same formula as inline PTX: ex2.approx and
rcp.approx on the special-function unit; absolute error a few float32 ulps of 1;
the default: against a float64 rollout it ends as close as the fp32 XLA
reference does, closer than libdevice, docs/basin.md) or ``"approx"`` (PTX
tanh.approx.f32, relative error ~2^-11: a speed bound, not float32 accuracy).
Both fp16 splits round by masking bits, not by a cast round trip a compiler may
fold away (``f32(f16(h))`` back to ``h`` would lose the low parts).

Everything else (the base step, the checkpoint distances) is float32.
Off GPU the kernel runs in Pallas interpret mode: a correctness check, not a
fast path (the CPU path is the native kernel, ``basin/native``).
"""
from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import lax
from jax.experimental import pallas as pl

from cpgjax import oscillators, solvers
from cpgjax.basin import fused
from cpgjax.maps import mlp

VERTEX_CHUNK = 32  # polyline vertices per distance pass (keeps [block, chunk] tensors in registers)


SMEM_BYTES = 200 * 1024  # shared memory a program may use (Hopper GPUs have 227 KiB per block)


def smem_bytes(params, precision: str = "tf32x3", block: int | None = None) -> int:
    """Shared memory one program needs, roughly: the hidden kernels it keeps resident (twice, as
    TF32 high and low parts, for the x3 precisions) and two staged [block, width] activations."""
    copies = {"tf32x3": 2, "tf32x3split": 2, "f16x3": 1}.get(precision, 1)
    total, width = 0, 0
    for m in (params.forward, params.backward):
        ls = mlp.layers(m)
        width = max(width, max(w.shape[1] for w, _ in ls[:-1]))
        total += sum(int(w.shape[0]) * int(w.shape[1]) * 4 * copies for w, _ in ls[1:-1])
    return total + 2 * (block or default_block(width)) * width * 4


def default_block(width: int) -> int:
    """Starts per program: 64, the fastest for widths 32 and 64 (benchmarks/basin_throughput.py, docs/basin.md)."""
    return 64


def supports(params, options: dict | None = None) -> bool:
    """Whether the kernel can run this CPG: a known base, tanh MLPs of equal hidden widths >= 16,
    and resident weights that fit in shared memory (width 128 at tf32x3 does not)."""
    if oscillators.flat_planar(params.base, params.base_params) is None:  # no planar field: the pure-JAX path
        return False
    for m in (params.forward, params.backward):
        ls = mlp.layers(m)
        widths = {w.shape[1] for w, _ in ls[:-1]}
        if len(widths) != 1 or min(widths) < 16:
            return False
    opts = options or {}
    return smem_bytes(params, opts.get("precision") or DEFAULT_PRECISION, opts.get("block")) <= SMEM_BYTES


def _pow2(n: int) -> int:
    return 1 << max(0, (int(n) - 1).bit_length())


PRECISIONS = ("tf32x3", "f16x3", "tf32x3split", "highest", "tf32")
# The default: the fastest float32-accurate form (it ends as close to a float64 rollout as the fp32 XLA
# reference; throughput and accuracy figures in docs/basin.md), and its resident weights fit at width 128.
DEFAULT_PRECISION = "f16x3"


def _dot_precision(name: str, interpret: bool):
    if name not in PRECISIONS:
        raise ValueError(f"unknown kernel precision {name!r}; use one of {', '.join(PRECISIONS)}")
    if name == "f16x3":  # fp16 operands, float32 accumulation: the dtype says it all
        return None
    if interpret or name == "highest":
        return lax.Precision.HIGHEST
    if name == "tf32x3":
        return lax.DotAlgorithmPreset.TF32_TF32_F32_X3
    return lax.DotAlgorithmPreset.TF32_TF32_F32  # tf32, and each product of tf32x3split


def _tf32_hi(x):
    """x rounded to TF32 (10 mantissa bits, to nearest): the low 13 bits cleared."""
    bits = lax.bitcast_convert_type(x, jnp.int32)
    return lax.bitcast_convert_type((bits + 0x1000) & ~0x1FFF, jnp.float32)


F16_TOP = 14  # the scaled hidden kernels' largest entry lies in [2^13, 2^14) (fp16's max is ~2^16)
F16_LO = 2048.0  # 2^11: the low parts' scale, so they stay normal fp16 numbers


def f16_split(w):
    """W -> (hi, lo, 1/s): W*s = hi + lo/2^11 to ~2^-22 of max|W*s|, hi and lo fp16, s a power of two."""
    _, e = jnp.frexp(jnp.max(jnp.abs(w)))  # max|W| in [2^(e-1), 2^e); e = 0 for an all-zero W
    k = jnp.clip(F16_TOP - e, -120, 120).astype(jnp.int32)
    s = lax.bitcast_convert_type((k + 127) << 23, jnp.float32)  # 2^k exactly (exp2 need not be)
    ws = w * s
    hi = _tf32_hi(ws)  # 11 significant bits: exact in fp16 (as _f16_parts, no f32(f16(x)) round trip)
    return hi.astype(jnp.float16), ((ws - hi) * F16_LO).astype(jnp.float16), 1.0 / s


def f16_parts(h):
    # hi by masking h to 11 significant bits (as _tf32_hi), not as f32(f16(h)): a compiler may
    # fold that round trip back to h (lo would come out 0).
    hi = _tf32_hi(h)
    return hi.astype(jnp.float16), ((h - hi) * F16_LO).astype(jnp.float16)


def _tanh_exp(x):
    x = jnp.clip(x, -fused.TANH_CLAMP, fused.TANH_CLAMP)
    return 1.0 - 2.0 / (jnp.exp(2.0 * x) + 1.0)


# 1 - 2 / (2^(2x log2 e) + 1) on the special-function unit: two MUFU ops (ex2, rcp,
# each within ~1 ulp) and three FMA-pipe ops, no branch. Absolute error a few
# float32 ulps of 1 everywhere; near x = 0 that is more than libdevice's tanhf,
# whose error there is relative. GPU sweeps run faster with it (docs/basin.md).
# x -> +inf: 2^x = inf, rcp = 0, tanh = 1; x -> -inf: 2^x = 0, tanh = -1 (no NaN).
_MUFU_TANH_PTX = """{
.reg .f32 e;
mul.ftz.f32 e, $1, 0f4038AA3B;
ex2.approx.ftz.f32 e, e;
add.ftz.f32 e, e, 0f3F800000;
rcp.approx.ftz.f32 e, e;
fma.rn.ftz.f32 $0, e, 0fC0000000, 0f3F800000;
}"""


def _tanh_mufu(x):
    from jax.experimental.pallas import triton as pltriton  # Pallas' Triton backend: the GPU path only

    [y] = pltriton.elementwise_inline_asm(_MUFU_TANH_PTX, args=[x], constraints="=f,f", pack=1,
                                          result_shape_dtypes=[jax.ShapeDtypeStruct(x.shape, x.dtype)])
    return y


def _tanh_mufu_emulated(x):  # the same formula for interpret mode (no PTX off GPU)
    return 1.0 - 2.0 / (jnp.exp2(x * jnp.float32(2.0 / 0.6931471805599453)) + 1.0)


def _tanh_approx(x):
    from jax.experimental.pallas import triton as pltriton  # Pallas' Triton backend: the GPU path only

    return pltriton.approx_tanh(x)


# name -> (GPU form, interpret-mode form). "approx" is PTX tanh.approx.f32 (one MUFU op,
# relative error ~2^-11: TF32-like, a speed bound, not float32 accuracy); interpret mode
# can only run the exact tanh in its place.
TANHS = {
    "libdevice": (jnp.tanh, jnp.tanh),
    "rational": (fused.tanh_f32, fused.tanh_f32),
    "exp": (_tanh_exp, _tanh_exp),
    "mufu": (_tanh_mufu, _tanh_mufu_emulated),
    "approx": (_tanh_approx, jnp.tanh),
}


def _pack(params, dt, poly, tol, split=False, f16=False):
    """Kernel operands: padded, transposed where rows are read one by one.

    ``split``: each hidden kernel W goes in as two operands, its TF32 high part
    and the rest (W - hi), for ``tf32x3split``; ``f16``: as its fp16 high and
    low parts (``f16_split``), the power of two going into the scalars.
    """
    inv_scales = []
    fw = fused.fold(params, dt)
    d = params.center.shape[0]
    dp = max(2, _pow2(d))

    def rows(w):  # [D, W] -> [DP, W], zero rows for padding coordinates
        return jnp.zeros((dp, w.shape[1]), jnp.float32).at[: w.shape[0]].set(w)

    def net(layers):
        (w0, b0), *hidden, (wl, bl) = layers
        hid = []
        for w, b in hidden:
            if f16:
                hi, lo, inv = f16_split(w)
                hid += [hi, lo, b]
                inv_scales.append(inv)
            else:
                hid += [_tf32_hi(w), w - _tf32_hi(w), b] if split else [w, b]
        return [rows(w0), b0] + hid + [rows(wl.T)], bl

    n1, bl1 = net(fw.f1)
    n2, bl2 = net(fw.f2)
    base_scal = oscillators.flat_planar(params.base, params.base_params)[1]
    scal = [tol * tol, fw.dt_base, fw.contraction] + list(bl1) + list(bl2) + list(base_scal) + inv_scales
    scal = jnp.stack([jnp.asarray(s, jnp.float32) for s in scal])
    scal = jnp.zeros((_pow2(scal.shape[0]),), jnp.float32).at[: scal.shape[0]].set(scal)
    m = poly.a.shape[0]
    mp = -(-m // VERTEX_CHUNK) * VERTEX_CHUNK
    # Padding vertices repeat vertex 0 with a zero edge: a duplicate point, harmless to a min.
    a = jnp.concatenate([poly.a, jnp.broadcast_to(poly.a[:1], (mp - m, d))])
    ab = jnp.concatenate([poly.ab, jnp.zeros((mp - m, d), jnp.float32)])
    inv = jnp.concatenate([poly.inv_len2, jnp.zeros((mp - m,), jnp.float32)])
    geo = [jnp.zeros((dp, mp), jnp.float32).at[:d].set(a.T), jnp.zeros((dp, mp), jnp.float32).at[:d].set(ab.T), inv]
    return n1, n2, scal, geo, d, dp, mp


class _Spec(NamedTuple):
    """The kernel's static shape and options (one per compiled variant)."""

    d: int  # state dimension
    depth1: int  # hidden layers of f1
    depth2: int  # hidden layers of f2
    mp: int  # polyline vertices, padded to VERTEX_CHUNK
    method: str  # "euler" or "rk4"
    plan: object  # checkpoints: n_ckpt, every
    precision: object  # jnp.dot precision of the hidden GEMMs
    split: bool  # tf32x3split: weights given as high and low parts
    f16: bool  # f16x3: fp16 high/low parts and a power of two per layer
    act: object  # tanh form
    base_fn: object  # the base's planar field over its flat scalars
    n_base: int  # how many scalars the base has
    streams: int  # independent slices of the block per loop body


def _load_net(spec: _Spec, r, depth, scal_ref, inv_at):
    """One MLP's operands read into registers: D rows of the first kernel, its bias, the hidden layers
    (per layer the weight operands and the bias; f16x3 also the layer's 1/s) and D columns of the last."""
    per = 3 if (spec.split or spec.f16) else 2
    w0 = [r[0][j, :] for j in range(spec.d)]
    b0 = r[1][...]
    hidden = []
    for i in range(depth - 1):
        ops = [r[2 + per * i + k][...] for k in range(per)]
        hidden.append(tuple(ops[:2] + [scal_ref[next(inv_at)], ops[2]] if spec.f16 else ops))
    wl = [r[-1][j, :] for j in range(spec.d)]
    return w0, b0, hidden, wl


def _matmul(spec: _Spec, h, ws):
    """One hidden GEMM [block, w] x [w, w] at the kernel's precision (f16x3 and tf32x3split written out)."""
    if spec.f16:
        hi_w, lo_w, inv = ws
        hi, lo = f16_parts(h)
        dot = functools.partial(jnp.dot, preferred_element_type=jnp.float32)
        return (dot(hi, hi_w) + (dot(hi, lo_w) + dot(lo, hi_w)) * jnp.float32(1.0 / F16_LO)) * inv
    if not spec.split:
        return jnp.dot(h, ws[0], precision=spec.precision, preferred_element_type=jnp.float32)
    hi_w, lo_w = ws
    hi = _tf32_hi(h)
    lo = h - hi
    dot = functools.partial(jnp.dot, precision=spec.precision, preferred_element_type=jnp.float32)
    return dot(hi, hi_w) + (dot(hi, lo_w) + dot(lo, hi_w))


def _apply(spec: _Spec, net, bl, xs):
    """The MLP on D lane vectors: broadcast multiply-adds in, GEMMs between, row reductions out."""
    w0, b0, hidden, wl = net
    h = b0[None, :]
    for j in range(spec.d):
        h = h + xs[j][:, None] * w0[j][None, :]
    h = spec.act(h)
    for layer in hidden:
        h = spec.act(_matmul(spec, h, layer[:-1]) + layer[-1][None, :])
    return [jnp.sum(h * wl[j][None, :], axis=1) + bl[j] for j in range(spec.d)]


def _dist2(spec: _Spec, a_ref, ab_ref, inv_ref, qs):
    """Squared distance of each lane's state to the polyline, VERTEX_CHUNK vertices per pass."""
    best = None
    for c in range(spec.mp // VERTEX_CHUNK):
        sl = pl.ds(c * VERTEX_CHUNK, VERTEX_CHUNK)
        aq = [qs[j][:, None] - a_ref[j, sl][None, :] for j in range(spec.d)]
        ab = [ab_ref[j, sl][None, :] for j in range(spec.d)]
        dot = aq[0] * ab[0]
        for j in range(1, spec.d):
            dot = dot + aq[j] * ab[j]
        t = jnp.clip(dot * inv_ref[sl][None, :], 0.0, 1.0)
        r2 = None
        for j in range(spec.d):
            rj = aq[j] - t * ab[j]
            r2 = rj * rj if r2 is None else r2 + rj * rj
        m = jnp.min(r2, axis=1)
        best = m if best is None else jnp.minimum(best, m)
    return best


def _kernel(spec: _Spec, *refs):
    d = spec.d
    per = 3 if (spec.split or spec.f16) else 2  # operands per hidden layer
    n1, n2 = 3 + per * (spec.depth1 - 1), 3 + per * (spec.depth2 - 1)
    q_ref, r1, r2 = refs[0], refs[1 : 1 + n1], refs[1 + n1 : 1 + n1 + n2]
    scal_ref, a_ref, ab_ref, inv_ref, qo_ref, far_ref = refs[1 + n1 + n2 :]
    n_scal = 3 + 2 * d + spec.n_base  # f16x3: each hidden layer's 1/s follows, f1's then f2's
    inv_at = iter(range(n_scal, n_scal + (spec.depth1 - 1) + (spec.depth2 - 1)))
    net1, net2 = _load_net(spec, r1, spec.depth1, scal_ref, inv_at), _load_net(spec, r2, spec.depth2, scal_ref, inv_at)
    tol2, dt_base, contraction = scal_ref[0], scal_ref[1], scal_ref[2]
    bl1 = [scal_ref[3 + j] for j in range(d)]
    bl2 = [scal_ref[3 + d + j] for j in range(d)]
    base_scal = [scal_ref[3 + 2 * d + i] for i in range(spec.n_base)]

    def increment(qs):
        p = _apply(spec, net1, bl1, qs)
        dx, dy = spec.base_fn(base_scal, p[0], p[1])
        pb = [p[0] + dx * dt_base, p[1] + dy * dt_base] + [p[j] - contraction * p[j] * dt_base for j in range(2, d)]
        return _apply(spec, net2, bl2, pb)

    def step(qs):  # each increment is already dt * f(q) (dt folded into f2)
        return solvers.get(spec.method)(lambda qs: tuple(increment(qs)), tuple(qs), None)

    def far_of(qs, far, k):  # `<=` is False for NaN: a diverged start counts as far
        return jnp.where(_dist2(spec, a_ref, ab_ref, inv_ref, qs) <= tol2, far, k)

    # ``streams`` independent slices of the block, stepped side by side in one loop body:
    # while one waits on its tensor-core products, the other's elementwise work can issue.
    sub = q_ref.shape[1] // spec.streams
    slices = [pl.ds(i * sub, sub) for i in range(spec.streams)]
    qss = tuple(tuple(q_ref[j, sl] for j in range(d)) for sl in slices)
    fars = tuple(far_of(qs, -1, 0).astype(jnp.int32) for qs in qss)

    def seg(k, carry):
        qss, fars = carry
        qss = lax.fori_loop(0, spec.plan.every, lambda _, qss: tuple(step(qs) for qs in qss), qss)
        return qss, tuple(far_of(qs, far, k) for qs, far in zip(qss, fars))

    qss, fars = lax.fori_loop(1, spec.plan.n_ckpt + 1, seg, (qss, fars))
    for sl, qs, far in zip(slices, qss, fars):
        for j in range(d):
            qo_ref[j, sl] = qs[j]
        far_ref[sl] = far


def chunk_fn(method: str, plan, block: int | None = None, precision: str | None = None, num_warps: int = 4,
             interpret: bool | None = None, platform: str | None = None, tanh: str = "mufu", streams: int = 1):
    """(params, poly, tol, dt, q0 [B, D]) -> (q [B, D], far [B]) by one pallas_call.

    ``platform`` overrides the default device's platform (to lower for GPU elsewhere).
    ``streams``: independent slices of each program's block stepped side by side (1, 2 or 4).
    ``block`` (starts per program) defaults to ``default_block`` (64). ``supports`` says whether the
    program's resident weights fit in shared memory; the sweep falls back to the XLA path otherwise.
    """

    def run(params, poly, tol, dt, q0):
        on_gpu = (platform or jax.devices()[0].platform) == "gpu"
        interp = (not on_gpu) if interpret is None else interpret
        name = precision or DEFAULT_PRECISION
        prec = _dot_precision(name, interp)
        if tanh not in TANHS:
            raise ValueError(f"unknown kernel tanh {tanh!r}; use one of {', '.join(TANHS)}")
        split, f16 = name == "tf32x3split", name == "f16x3"
        n1, n2, scal, geo, d, dp, mp = _pack(params, dt, poly, tol, split, f16)
        b = q0.shape[0]
        width = max(w.shape[-1] for w in jax.tree_util.tree_leaves((params.forward, params.backward)))
        if streams not in (1, 2, 4):
            raise ValueError(f"kernel streams must be 1, 2 or 4, not {streams!r}")
        blk = min(block or default_block(width), max(16 * streams, _pow2(b)))
        bp = -(-b // blk) * blk
        qt = jnp.zeros((dp, bp), jnp.float32).at[:d, :b].set(q0.T)
        if bp > b:
            qt = qt.at[:d, b:].set(q0[-1][:, None])
        operands = [qt] + n1 + n2 + [scal] + geo

        def full(x):
            return pl.BlockSpec(x.shape, lambda i, nd=x.ndim: (0,) * nd)

        in_specs = [pl.BlockSpec((dp, blk), lambda i: (0, i))] + [full(x) for x in operands[1:]]
        out_specs = [pl.BlockSpec((dp, blk), lambda i: (0, i)), pl.BlockSpec((blk,), lambda i: (i,))]
        base_fn, base_scal = oscillators.flat_planar(params.base, params.base_params)
        spec = _Spec(d=d, depth1=len(mlp.layers(params.forward)) - 1, depth2=len(mlp.layers(params.backward)) - 1, mp=mp,
                     method=method, plan=plan, precision=prec, split=split, f16=f16, act=TANHS[tanh][1 if interp else 0],
                     base_fn=base_fn, n_base=len(base_scal), streams=streams)
        kern = functools.partial(_kernel, spec)
        kwargs = {}
        if on_gpu and not interp:
            from jax.experimental.pallas import triton as pltriton  # Pallas' Triton backend: the GPU path only

            kwargs["compiler_params"] = pltriton.CompilerParams(num_warps=num_warps, num_stages=1)
        qo, far = pl.pallas_call(
            kern, grid=(bp // blk,), in_specs=in_specs, out_specs=out_specs,
            out_shape=[jax.ShapeDtypeStruct((dp, bp), jnp.float32), jax.ShapeDtypeStruct((bp,), jnp.int32)],
            interpret=interp, name="cpg_basin_sweep", **kwargs,
        )(*operands)
        return qo[:d, :b].T, far[:b]

    return run
