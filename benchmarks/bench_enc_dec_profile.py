"""Where one ENC-DEC training iteration spends its time, and what the usual LSTM speed-ups give on this machine.

    python benchmarks/bench_enc_dec_profile.py [--configs small:32,small:144,paper:32] [--repeats 4]
                                               [--sections split,ops,variants] [--variants unroll2,...]

For each size and decoding length (batch 200, encoder 96 blocks, float32, untrained weights, as the
training section of ``bench_enc_dec.py``):

- ``split``: the training step (`jbc.models.enc_dec_training._train_step`, one instance) against its parts:
  drawing the windows, the loss alone, the loss and its gradient. The step is one program, so there are
  no host transfers inside it to time.
- ``ops``: XLA's own time per operation from a `jax.profiler` trace of the loss and its gradient, summed
  into matrix products (XLA's dots and the dot fusions it hands to YNNPACK) and the other (elementwise)
  fusions, inside the scans' loops and outside them.
- ``variants``: the loss and its gradient written other ways, each checked against the library's to
  1e-5 relative before it is timed, in alternation with it (repeats x a median of 3; the least of those):
  ``unrollN`` (`lax.scan` unrolled N steps), ``hoisted`` (time-major, the input projection of every step
  as one matrix product before the scan), ``custom_vjp`` (hoisted, with a hand-written backward scan
  that keeps the gates and forms the recurrent weight's gradient as one matrix product after the scan,
  as cuDNN does) and ``tanh_gates`` (sigmoid as ``0.5 tanh(x / 2) + 1/2``).

Prints Markdown tables; the variants' column is the library's time over the variant's (above 1: faster).
"""

from __future__ import annotations

import argparse
import collections
import datetime
import functools
import glob
import gzip
import json
import platform
import re
import sys
import tempfile
from pathlib import Path

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from bench_enc_dec import _median_time, _model  # noqa: E402

from jbc.models import enc_dec as ed  # noqa: E402
from jbc.models.enc_dec_training import _optimizer, _train_step, _window_loss, training_windows  # noqa: E402

BATCH, N_ENC, T = 200, 96, 35040


# --- variants of the loss (the library's is `_window_loss`: a per-window vmap of flax's OptimizedLSTMCell) --

def _kernels(p):
    gates = "ifgo"  # flax's OptimizedLSTMCell: input kernels i*, recurrent kernels and biases h*
    return (jnp.concatenate([p[f"i{g}"]["kernel"] for g in gates], -1),
            jnp.concatenate([p[f"h{g}"]["kernel"] for g in gates], -1),
            jnp.concatenate([p[f"h{g}"]["bias"] for g in gates], -1))


def _forward_scan(kh, zx, keep, c0, h0):
    def body(carry, inputs):
        c, h = carry
        z, k = inputs
        i, f, g, o = jnp.split(z + h @ kh, 4, -1)
        i, f, g, o = jax.nn.sigmoid(i), jax.nn.sigmoid(f), jnp.tanh(g), jax.nn.sigmoid(o)
        c_new = f * c + i * g
        tc = jnp.tanh(c_new)
        c_new, h_new = jnp.where(k, c_new, c), jnp.where(k, o * tc, h)
        return (c_new, h_new), (h_new, (c, h, i, f, g, o, tc))

    (c, h), (hs, saved) = jax.lax.scan(body, (c0, h0), (zx, keep))
    return (c, h, hs), saved


@jax.custom_vjp
def _lstm_custom(kh, zx, keep, c0, h0):
    return _forward_scan(kh, zx, keep, c0, h0)[0]


def _lstm_custom_fwd(kh, zx, keep, c0, h0):
    out, saved = _forward_scan(kh, zx, keep, c0, h0)
    return out, (kh, keep, saved)


def _lstm_custom_bwd(res, cts):
    kh, keep, (cs, hs_prev, i, f, g, o, tc) = res
    dc_end, dh_end, dhs = cts

    def body(carry, inputs):
        dc, dh = carry
        dh_t, k, c, i, f, g, o, tc = inputs
        dh = dh + dh_t
        dct = dc + dh * o * (1 - tc * tc)
        dz = jnp.where(k, jnp.concatenate([dct * g * i * (1 - i), dct * c * f * (1 - f), dct * i * (1 - g * g),
                                           dh * tc * o * (1 - o)], -1), 0.0)
        return (jnp.where(k, dct * f, dc), jnp.where(k, dz @ kh.T, dh)), dz

    (dc0, dh0), dz = jax.lax.scan(body, (dc_end, dh_end), (dhs, keep, cs, i, f, g, o, tc), reverse=True)
    n, b, p4 = dz.shape
    return hs_prev.reshape(n * b, -1).T @ dz.reshape(n * b, p4), dz, None, dc0, dh0


_lstm_custom.defvjp(_lstm_custom_fwd, _lstm_custom_bwd)


def _time_major_loss(model, enc, u, target, *, custom: bool):
    def layer(p, xs, keep, c0, h0):
        ki, kh, b = _kernels(p)
        n, batch, width = xs.shape
        zx = (xs.reshape(n * batch, width) @ ki + b).reshape(n, batch, -1)
        return _lstm_custom(kh, zx, keep, c0, h0) if custom else _forward_scan(kh, zx, keep, c0, h0)[0]

    batch, n = enc.shape[:2]
    zeros = jnp.zeros((batch, model.config.hidden), enc.dtype)
    c, h, _ = layer(model.params["encoder"], jnp.swapaxes(enc, 0, 1), jnp.arange(n) >= n - model.n_past, zeros,
                    zeros)
    _, _, hs = layer(model.params["decoder"], jnp.swapaxes(u, 0, 1), jnp.ones(u.shape[1], bool), c, h)
    _, _, head = ed._modules(model.config)
    pred = jnp.swapaxes(head.apply({"params": model.params["head"]}, hs), 0, 1)
    return jnp.mean(jnp.square(pred - target))


def _flax_loss(model, enc, u, target, *, unroll=1, gate_fn=jax.nn.sigmoid):
    cell = nn.OptimizedLSTMCell(model.config.hidden, gate_fn=gate_fn)
    _, _, head = ed._modules(model.config)

    def one(e, v):
        n = e.shape[0]
        zeros = jnp.zeros((model.config.hidden,), e.dtype)

        def encode(carry, inputs):
            t, w = inputs
            new, _ = cell.apply({"params": model.params["encoder"]}, carry, w)
            return jax.tree.map(lambda a, b: jnp.where(t >= n - model.n_past, a, b), new, carry), None

        state, _ = jax.lax.scan(encode, (zeros, zeros), (jnp.arange(n), e), unroll=unroll)
        _, hs = jax.lax.scan(lambda c, x: cell.apply({"params": model.params["decoder"]}, c, x), state, v,
                             unroll=unroll)
        return head.apply({"params": model.params["head"]}, hs)

    return jnp.mean(jnp.square(jax.vmap(one)(enc, u) - target))


VARIANTS = {
    "unroll2": functools.partial(_flax_loss, unroll=2),
    "unroll4": functools.partial(_flax_loss, unroll=4),
    "unroll8": functools.partial(_flax_loss, unroll=8),
    "hoisted": functools.partial(_time_major_loss, custom=False),
    "custom_vjp": functools.partial(_time_major_loss, custom=True),
    "tanh_gates": functools.partial(_flax_loss, gate_fn=lambda x: 0.5 * jnp.tanh(0.5 * x) + 0.5),
}


# --- the sections ----------------------------------------------------------------------------------------

def _setup(name, length):
    rng = np.random.default_rng(0)
    w = jnp.asarray(np.cumsum(rng.normal(0, 0.05, (T, 21)), axis=0), jnp.float32)
    model = _model(name, jnp.float32, key=0)
    windows = dict(batch=BATCH, n_enc=N_ENC, length=length, low=N_ENC, high=T - length + 1)
    enc, u, target = training_windows(w, jax.random.key(3), **windows)
    return w, model, windows, (enc, u, target)


def _grad_fn(loss, model, data):
    return jax.jit(jax.value_and_grad(lambda p: loss(model.replace(params=p), *data)))


def split(name, length, repeats) -> list[str]:
    w, model, windows, data = _setup(name, length)
    stacked = ed.stack([model])
    opt_state = jax.vmap(_optimizer(1e-4, 1.0).init)(stacked.params)
    keys = jax.vmap(jax.random.key)(jnp.arange(1))
    kw = dict(batch=BATCH, n_enc=N_ENC, length=length, high=windows["high"])
    parts = {
        "training step": lambda: _train_step(stacked, opt_state, keys, 1, w, 1e-4, 1.0, **kw),
        "windows": functools.partial(jax.jit(lambda k: training_windows(w, k, **windows)), jax.random.key(1)),
        "loss": functools.partial(jax.jit(_window_loss), model, *data),
        "loss and gradient": functools.partial(_grad_fn(_window_loss, model, data), model.params),
    }
    times = {k: [] for k in parts}
    for _ in range(repeats):
        for k, fn in parts.items():
            times[k].append(_median_time(fn, 3))
    step = min(times["training step"])
    return [f"| {name} | {length} | {k} | {1e3 * min(v):.1f} | {min(v) / step:.2f} |" for k, v in times.items()]


def ops(name, length) -> str:
    _, model, _, data = _setup(name, length)
    fn = _grad_fn(_window_loss, model, data).lower(model.params).compile()
    jax.block_until_ready(fn(model.params))
    runs = 3
    with tempfile.TemporaryDirectory() as folder:
        with jax.profiler.trace(folder, create_perfetto_trace=True):
            for _ in range(runs):
                jax.block_until_ready(fn(model.params))
        events = json.load(gzip.open(glob.glob(f"{folder}/**/*.trace.json.gz", recursive=True)[0]))["traceEvents"]
    total, calls = collections.Counter(), collections.Counter()
    for e in events:
        if e.get("ph") == "X" and not e["name"].startswith(("$", "Thunk", "while")):
            total[e["name"]] += e.get("dur", 0) / 1e3 / runs
            calls[e["name"]] += 1
    # matrix products: XLA's dots and the fusions it hands to YNNPACK/XNNPACK (named for the dot_general
    # they compute in the compiled program's metadata)
    hlo = fn.as_text()
    products = {m.group(1) for m in re.finditer(r"^\s*%?([\w.-]+) = [^\n]*?(?: dot\(|op_name=\"[^\"]*dot_general\")",
                                                hlo, re.M)}
    kinds = collections.Counter()
    for op, ms in total.items():
        where = "in the scans' loops" if calls[op] > runs else "outside them"
        kinds[(where, "matrix products" if op in products else "other fusions")] += ms
    whole = sum(kinds.values())
    return " | ".join([f"| {name} | {length}"] + [f"{kinds[(w, k)]:.0f} ({100 * kinds[(w, k)] / whole:.0f} %)"
                                                  for w in ("in the scans' loops", "outside them")
                                                  for k in ("matrix products", "other fusions")]) + " |"


def variants(name, length, repeats, labels) -> list[str]:
    _, model, _, data = _setup(name, length)
    ref_fn = _grad_fn(_window_loss, model, data)
    ref = ref_fn(model.params)
    rows = []
    for label in labels:
        fn = _grad_fn(VARIANTS[label], model, data)
        got = fn(model.params)
        rel = max(float(jnp.max(jnp.abs(a - b)) / jnp.max(jnp.abs(b)))
                  for a, b in zip(jax.tree.leaves(got), jax.tree.leaves(ref)))
        if rel > 1e-5:
            raise AssertionError(f"{label}: the loss or its gradient differs from the library's by {rel:.1e}")
        lib, var = [], []
        for _ in range(repeats):
            lib.append(_median_time(lambda: ref_fn(model.params), 3))
            var.append(_median_time(lambda: fn(model.params), 3))
        rows.append(f"| {name} | {length} | {label} | {1e3 * min(lib):.1f} | {1e3 * min(var):.1f} | "
                    f"{min(lib) / min(var):.2f} | {rel:.0e} |")
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--configs", default="small:32,small:144,paper:32",
                        help="size:decoding length pairs, comma-separated")
    parser.add_argument("--sections", default="split,ops,variants")
    parser.add_argument("--repeats", type=int, default=4)
    parser.add_argument("--variants", default=",".join(VARIANTS), help=f"of {', '.join(VARIANTS)}")
    args = parser.parse_args()
    configs = [(c.split(":")[0], int(c.split(":")[1])) for c in args.configs.split(",")]
    sections = args.sections.split(",")
    print(f"{datetime.date.today()}, {platform.machine()}, {jax.devices()[0].device_kind}, jax {jax.__version__}, "
          f"float32, batch {BATCH}, encoder {N_ENC} blocks")
    if "split" in sections:
        print("\n| size | decoding length | part | ms | / training step |\n|---|---|---|---|---|")
        for c in configs:
            print("\n".join(split(*c, args.repeats)), flush=True)
    if "ops" in sections:
        print("\n| size | decoding length | loops: matrix products (ms) | loops: other | outside: matrix products "
              "| outside: other |\n|---|---|---|---|---|---|")
        for c in configs:
            print(ops(*c), flush=True)
    if "variants" in sections:
        print("\n| size | decoding length | variant | library (ms) | variant (ms) | library / variant | "
              "gradient rel. difference |\n|---|---|---|---|---|---|---|")
        for c in configs:
            print("\n".join(variants(*c, args.repeats, args.variants.split(","))), flush=True)


if __name__ == "__main__":
    main()
