"""ENC-DEC speed: whole-horizon Jacobians, training throughput (against PyTorch), the SQP's QP forms, the MPC step.

    python benchmarks/bench_enc_dec.py [--sections derivatives,training,qp,step] [--configs small,paper]
                                       [--model SMALL.h5] [--torch-python /tmp/torchvenv/bin/python] [--repeats 3]
                                       [--qp-forms banded,condensed,lags32,order16,order24]

Sections (each prints a Markdown table; medians of ``--repeats`` after a compiling call):

- ``derivatives``: for each size and dtype, the forward pass of ``predict`` over
  H = 96 blocks and the whole-horizon Jacobian of its outputs ``(y, z) [96, 9]``
  in the controls ``u_c [96, 9]`` (864 x 864) by `jax.jacfwd`, `jax.jacrev` and
  `jax.linearize` + `jax.vmap`, and the per-block Jacobians of the decoder's
  recursion (`jbc.solvers.linearize.linearize`; ``fx`` is ``[96, 2p, 2p]``),
  chained through the horizon where that is affordable (small). Every route
  is checked against `jax.jacfwd` before it is timed.
- ``training``: windows per second of one training iteration (`jbc.models.enc_dec_training`:
  batch 200, clipping, Adam) at fixed decoding lengths, one instance, and for
  the small size five instances under one `jax.vmap` against five one after
  another; with ``--torch-python``, the same sizes, batch and lengths in PyTorch
  (`benchmarks/bench_enc_dec_torch.py`, run as a subprocess in its own
  environment), as ratios measured in this run.
- ``qp``: one cold SQP solve (12 QPs, BFGS) of
  `jbc.experiments.mpc_runs.problem_after_rule_based` with the QP forms of
  ``--qp-forms`` (`jbc.solvers.sqp.SqpSettings`): ``banded``, ``condensed`` (the
  whole Jacobian), ``lagsN`` (``jacobian_lags=N``) and ``orderN``
  (``reduced_order=N``), objective and time split; also after 30 QPs.
  The banded form is not run for the paper's size: its QPs would carry
  96 x 1024 state variables and about 1e8 nonzeros.
- ``step``: a day (``--step-blocks``) of closed loop (`jbc.control.mpc.MpcController`, warm started) on
  the JAX plant from 02-11 after 96 rule-based blocks (the controller's past), per size of ``--configs``:
  the small one from ``--model`` (or untrained), the paper's untrained (its SQP ends after few QPs, so
  its time is mostly derivatives); the controller as ``jbc mpc`` builds it: median and 95th percentile
  step time.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import json
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

H = 96


def _median_time(fn, repeats: int) -> float:
    jax.block_until_ready(fn())  # compiles
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        jax.block_until_ready(fn())
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def _model(config_name: str, dtype, key=0):
    from jbc.models import enc_dec as ed
    from jbc.models.scaling import Standardizer

    # data-like scales: temperatures around 20 degC, powers of a few kW (timings do not depend on the values)
    scaler = Standardizer(jnp.full(21, 20.0, jnp.float32), jnp.full(21, 5.0, jnp.float32))
    return ed.init_enc_dec(jax.random.key(key), scaler, config=ed.CONFIGS[config_name]).astype(dtype)


def _problem(model, dtype):
    from jbc.solvers.mpc_problem import MpcProblem

    rng = np.random.default_rng(0)
    past = jnp.asarray(20.0 + rng.normal(0.0, 2.0, (96, 21)), dtype)
    u_nc = jnp.asarray(np.stack([rng.uniform(0, 500, H), rng.uniform(5, 15, H), rng.uniform(40, 80, H)], 1), dtype)
    return MpcProblem(model, jax.jit(model.init_state)(past), u_nc, jnp.full(H, 1.0, dtype), jnp.zeros(H, dtype))


def derivatives(configs, repeats) -> None:
    from jbc.solvers.linearize import chain, horizon_jacobian, linearize, rollout
    from jbc.solvers.sqp import default_controls

    print("\n| size | dtype | forward | jacfwd | jacrev | linearize + vmap | per-block jacfwd (fx [96, 2p, 2p]) | "
          "chained to the horizon | largest difference to jacfwd |")
    print("|---|---|---|---|---|---|---|---|---|")
    for name in configs:
        for dtype in (jnp.float32, jnp.float64):
            reps = 1 if name == "paper" and dtype == jnp.float64 else repeats
            model = _model(name, dtype)
            problem = _problem(model, dtype)
            u = jnp.asarray(default_controls(H), dtype)

            def outputs(u_c):
                y, z = model.predict(problem.state, jnp.concatenate([u_c, problem.disturbances], axis=-1))
                return jnp.concatenate([y, z], axis=-1)

            fwd = jax.jit(outputs)
            jf, jr = jax.jit(jax.jacfwd(outputs)), jax.jit(jax.jacrev(outputs))

            @jax.jit
            def jl(u_c):
                _, f_jvp = jax.linearize(outputs, u_c)
                basis = jnp.eye(H * 9, dtype=u_c.dtype).reshape(H * 9, H, 9)
                return jnp.moveaxis(jax.vmap(f_jvp)(basis), 0, -1).reshape(H, 9, H, 9)

            ref = np.asarray(jf(u))
            diffs = [np.max(np.abs(np.asarray(jr(u)) - ref)), np.max(np.abs(np.asarray(jl(u)) - ref))]
            x = jax.jit(rollout)(problem, u).x
            lin_fn = jax.jit(linearize)
            row = [_median_time(lambda: fwd(u), reps), _median_time(lambda: jf(u), reps),
                   _median_time(lambda: jr(u), reps), _median_time(lambda: jl(u), reps),
                   _median_time(lambda: lin_fn(problem, x, u), reps)]
            if name == "small":
                chain_fn = jax.jit(lambda p, x, u: chain(linearize(p, x, u)))
                dy, dz = chain_fn(problem, x, u)
                ry, rz = jax.jit(horizon_jacobian)(problem, u)
                diffs.append(max(np.max(np.abs(np.asarray(dy) - np.asarray(ry))),
                                 np.max(np.abs(np.asarray(dz) - np.asarray(rz)))))
                row.append(_median_time(lambda: chain_fn(problem, x, u), reps))
            else:
                row.append(float("nan"))
            cells = [f"{t * 1e3:.1f} ms" if t == t else "-" for t in row]
            print(f"| {name} | {jnp.dtype(dtype).name} | " + " | ".join(cells)
                  + f" | {max(diffs):.1e} (scale {np.max(np.abs(ref)):.1e}) |", flush=True)


def _jax_windows_per_s(config_name, length, instances, iterations, *, vmapped=True) -> float:
    from jbc.models import enc_dec as ed
    from jbc.models.enc_dec_training import _optimizer, _train_step  # the training loop's own step

    rng = np.random.default_rng(0)
    w = jnp.asarray(np.cumsum(rng.normal(0, 0.05, (35040, 21)), axis=0), jnp.float32)
    models = [_model(config_name, jnp.float32, key=i) for i in range(instances)]
    members = [models] if vmapped else [[m] for m in models]
    groups = [ed.stack(ms) for ms in members]
    opt = _optimizer(1e-4, 1.0)
    states = [jax.vmap(opt.init)(g.params) for g in groups]
    keys = [jax.vmap(jax.random.key)(jnp.arange(len(ms))) for ms in members]
    kw = dict(batch=200, n_enc=96, length=length, high=35040 - length + 1)

    def run(it):
        for i, g in enumerate(groups):
            groups[i], states[i], loss = _train_step(g, states[i], keys[i], it, w, 1e-4, 1.0, **kw)
        return loss

    jax.block_until_ready(run(0))
    t = time.perf_counter()
    for it in range(1, iterations + 1):
        loss = run(it)
    jax.block_until_ready(loss)
    return 200 * instances * iterations / (time.perf_counter() - t)


def _torch_windows_per_s(torch_python, config_name, length, instances, iterations) -> float:
    from jbc.models.enc_dec import CONFIGS

    cfg = CONFIGS[config_name]
    cmd = [torch_python, str(Path(__file__).with_name("bench_enc_dec_torch.py")), "--hidden", str(cfg.hidden),
           "--mlp", ",".join(map(str, cfg.mlp)), "--n-past", "96", "--batch", "200", "--lengths", str(length),
           "--iterations", str(iterations), "--warmup", "2", "--instances", str(instances)]
    out = subprocess.run(cmd, capture_output=True, text=True, check=True).stdout
    return float(json.loads(out.strip().splitlines()[-1])["windows_per_s"])


def training(configs, torch_python, lengths=(8, 32, 144)) -> None:
    print("\n| size | decoding length | instances | jbc (JAX) windows/s | PyTorch windows/s | jbc / PyTorch |")
    print("|---|---|---|---|---|---|")
    for name in configs:
        its = 20 if name == "small" else 3
        for length in lengths:
            jx = _jax_windows_per_s(name, length, 1, its)
            tr = _torch_windows_per_s(torch_python, name, length, 1, its) if torch_python else float("nan")
            print(f"| {name} | {length} | 1 | {jx:.0f} | {tr:.0f} | {jx / tr:.2f} |", flush=True)
    if "small" in configs:
        print("\n| size | decoding length | 5 instances under one vmap (windows/s) | 5 one after another | ratio |")
        print("|---|---|---|---|---|")
        for length in lengths:
            v = _jax_windows_per_s("small", length, 5, 10)
            s = _jax_windows_per_s("small", length, 5, 10, vmapped=False)
            print(f"| small | {length} | {v:.0f} | {s:.0f} | {v / s:.2f} |", flush=True)


def _qp_form(label: str) -> dict:
    """``SqpSettings`` arguments of a ``--qp-forms`` entry."""
    if label in ("banded", "condensed"):
        return {"qp_form": label}
    for prefix, key in (("lags", "jacobian_lags"), ("order", "reduced_order")):
        if label.startswith(prefix) and label[len(prefix):].isdigit():
            return {"qp_form": "condensed", key: int(label[len(prefix):])}
    raise SystemExit(f"--qp-forms: expected banded, condensed, lagsN or orderN, got {label!r}")


def qp_forms(configs, model_path, repeats, forms) -> None:
    from jbc.experiments.mpc_runs import problem_after_rule_based
    from jbc.models import load_model
    from jbc.sims.weather import synthetic_weather
    from jbc.solvers import sqp

    weather = synthetic_weather("barcelona", seed=1, years=1)
    print("\n| size | QP form | objective after 12 QPs | time (s) | derivatives | QP build | QP solve | "
          "Clarabel iterations per QP | objective after 30 QPs | time (s) |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for name in configs:
        model = load_model(model_path)[0].astype(jnp.float64) if (model_path and name == "small") \
            else _model(name, jnp.float64)
        problem = problem_after_rule_based(model, weather, start="02-10")
        for label in forms:
            if label == "banded" and name != "small":
                continue
            settings = sqp.SqpSettings(**_qp_form(label))
            sqp.solve(problem, settings=dataclasses.replace(settings, max_iter=1))  # compiles
            sols = [sqp.solve(problem, settings=settings) for _ in range(repeats if label != "banded" else 1)]
            sol = sorted(sols, key=lambda s: s.time_s["total"])[len(sols) // 2]
            long = sqp.solve(problem, settings=dataclasses.replace(settings, max_iter=30)) \
                if label != "banded" else None
            ts = sol.time_s
            tail = f"{long.objective:.2f} | {long.time_s['total']:.2f}" if long is not None else "- | -"
            print(f"| {name} | {label} | {sol.objective:.2f} | {ts['total']:.2f} | {ts['derivatives']:.2f} | "
                  f"{ts['qp_build']:.2f} | {ts['qp_solve']:.2f} | {np.median(sol.qp_iterations):.0f} | {tail} |",
                  flush=True)


def step_times(configs, model_path, n_blocks: int = 96) -> None:
    """The closed-loop step of ``jbc mpc``'s controller: the small size from ``model_path`` (untrained when
    None), the paper's untrained (its SQP ends after few QPs: the time is that of its derivatives)."""
    from jbc.models import enc_dec as ed

    with tempfile.TemporaryDirectory() as tmp:
        for name in configs:
            path = model_path if name == "small" else None
            if path is None:
                path = Path(tmp) / f"untrained_{name}.h5"
                ed.save_enc_dec(_model(name, jnp.float32), path)
            _step_time(path, n_blocks)


def _step_time(model_path, n_blocks: int) -> None:
    from jbc.control import run_closed_loop
    from jbc.experiments.mpc_runs import mpc_controller
    from jbc.sims.plant import JaxPlant
    from jbc.sims.weather import synthetic_weather

    _, controller = mpc_controller(model_path)
    weather = synthetic_weather("barcelona", seed=1, years=1)
    res = run_closed_loop(controller, JaxPlant(), weather, start="02-11", n_blocks=n_blocks, warmup_blocks=96,
                          progress=True)
    t = np.asarray(res.trajectory["solve_time_s"])
    it = np.asarray(res.trajectory["iterations"])
    st = controller.settings
    print(f"\nclosed-loop step ({model_path}, {st.qp_form} QPs, Jacobian lags {st.jacobian_lags}, reduced order "
          f"{st.reduced_order}): median {np.median(t):.2f} s, 95th "
          f"percentile {np.percentile(t, 95):.2f} s, max {np.max(t):.2f} s over {len(t)} steps; median "
          f"{np.median(it):.0f} QPs; {res.n_fallback} fallbacks")


def main(argv=None) -> int:
    jax.config.update("jax_enable_x64", True)
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--sections", default="derivatives,training,qp,step")
    p.add_argument("--configs", default="small,paper")
    p.add_argument("--model", type=Path, help="a trained small ENC-DEC file (jbc train) for the qp and step sections")
    p.add_argument("--torch-python", help="the python of an environment with PyTorch, for the training peer")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--step-blocks", type=int, default=96, help="recorded closed-loop steps of the step section")
    p.add_argument("--qp-forms", default="banded,condensed,lags32,order16,order24",
                   help="the qp section's QP forms: banded, condensed, lagsN, orderN")
    args = p.parse_args(argv)
    configs = args.configs.split(",")
    sections = args.sections.split(",")
    print(f"{datetime.date.today()}, {platform.machine()}, {platform.processor() or 'cpu'}, Python "
          f"{platform.python_version()}, jax {jax.__version__}, devices {jax.devices()}")
    if "derivatives" in sections:
        derivatives(configs, args.repeats)
    if "training" in sections:
        training(configs, args.torch_python)
    if "qp" in sections:
        qp_forms(configs, args.model, args.repeats, args.qp_forms.split(","))
    if "step" in sections:
        step_times(configs, args.model, args.step_blocks)
    return 0


if __name__ == "__main__":
    sys.exit(main())
