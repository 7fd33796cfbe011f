"""ENC-DEC training throughput in PyTorch: the peer of jbc's ``benchmarks/bench_enc_dec.py``.

    /tmp/torchvenv/bin/python benchmarks/bench_enc_dec_torch.py --hidden 64 --mlp 64,64

Trains an LSTM encoder-decoder of the same shapes and per-step arithmetic as
jbc's ENC-DEC (`jbc.models.enc_dec`, `jbc.models.enc_dec_training`) and
reports its training speed in windows per second. The encoder (``nn.LSTM``,
21 channels ``(u, y, z)``) reads ``--n-past`` rows from a zero state, the
decoder (``nn.LSTM``, the 12 inputs ``u``) starts from the encoder's final
``(h, c)`` and reads ``L`` rows, and an MLP head (SiLU) maps every decoder
output to the 9 standardised ``(y, z)``. Loss: their mean squared error;
the gradient's global norm is clipped at 1, then Adam (``--lr``, 1e-4).

Each iteration draws one decoding length ``L`` from ``--lengths`` (with
NumPy's generator seeded by ``(seed, iteration)``, as jbc's
`TrainSettings.decode_length`, warm-up iterations counted from 0) and, per
instance, ``--batch`` windows uniformly from one synthetic standardised
random walk ``[35040, 21]``; gathering the windows is part of the timed
iteration. ``--instances`` independent models train one after another in
each iteration (jbc trains them at once under ``vmap``).

Standalone (torch, numpy and the standard library; never jbc), because it
runs in its own environment: jbc's benchmark calls it as a subprocess
(``--torch-python PATH``). Prints one JSON line to stdout; progress and the
loss go to stderr.

OpenMP threads wait passively (``OMP_WAIT_POLICY=PASSIVE`` unless set): on a
busy machine spinning threads made oneDNN's LSTM about 20x slower with 2
threads (4.8 s against 0.19 s for one encoder forward and backward).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # read when torch loads its OpenMP runtime

import numpy as np
import torch
from torch import nn

PAPER_LENGTHS = (2, 4, 6, 8, 10, 16, 24, 32, 64, 88, 144)
N_U, N_W, N_OUT = 12, 21, 9
ROWS = 35_040  # one year of 15-minute blocks


def int_list(text: str) -> list[int]:
    return [int(v) for v in text.split(",") if v.strip()]


class EncDec(nn.Module):
    def __init__(self, hidden: int, mlp: list[int]):
        super().__init__()
        self.encoder = nn.LSTM(N_W, hidden, batch_first=True)
        self.decoder = nn.LSTM(N_U, hidden, batch_first=True)
        layers, width = [], hidden
        for w in mlp:
            layers += [nn.Linear(width, w), nn.SiLU()]
            width = w
        self.head = nn.Sequential(*layers, nn.Linear(width, N_OUT))

    def forward(self, enc: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        _, state = self.encoder(enc)  # from zero (h, c)
        out, _ = self.decoder(u, state)  # [batch, L, hidden]
        return self.head(out)


def synthetic_series(seed: int) -> torch.Tensor:
    """A standardised random walk ``[ROWS, 21]`` (float32)."""
    x = np.cumsum(np.random.default_rng(seed).standard_normal((ROWS, N_W)), axis=0)
    return torch.from_numpy(((x - x.mean(0)) / x.std(0)).astype(np.float32))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--hidden", type=int, default=64, help="LSTM state size (default 64)")
    ap.add_argument("--mlp", type=int_list, default=[64, 64], help="head widths, comma list (default 64,64)")
    ap.add_argument("--n-past", type=int, default=96, help="encoder rows (default 96)")
    ap.add_argument("--batch", type=int, default=200, help="windows per iteration and instance (default 200)")
    ap.add_argument("--lengths", type=int_list, default=list(PAPER_LENGTHS),
                    help="decoding lengths drawn from, comma list (default the paper's 11)")
    ap.add_argument("--iterations", type=int, default=50, help="timed iterations (default 50)")
    ap.add_argument("--warmup", type=int, default=5, help="untimed iterations first (default 5)")
    ap.add_argument("--threads", type=int, default=2, help="torch.set_num_threads (default 2)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--instances", type=int, default=1, help="independent models trained per iteration")
    ap.add_argument("--lr", type=float, default=1e-4, help="Adam's learning rate (default 1e-4)")
    args = ap.parse_args()
    if min(args.lengths, default=0) < 1 or args.iterations < 1 or args.warmup < 0 or args.instances < 1:
        ap.error("need lengths >= 1, iterations >= 1, warmup >= 0 and instances >= 1")

    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    w = synthetic_series(args.seed)
    models = [EncDec(args.hidden, args.mlp) for _ in range(args.instances)]
    opts = [torch.optim.Adam(m.parameters(), lr=args.lr) for m in models]
    gen = torch.Generator().manual_seed(args.seed)
    enc_offsets = torch.arange(-args.n_past, 0)
    dec_offsets = torch.arange(max(args.lengths))

    def iteration(length: int) -> list[float]:
        losses = []
        for model, opt in zip(models, opts):
            starts = torch.randint(args.n_past, ROWS - length + 1, (args.batch, 1), generator=gen)
            enc = w[starts + enc_offsets]  # [batch, n_past, 21]
            dec = w[starts + dec_offsets[:length]]  # [batch, L, 21]
            loss = nn.functional.mse_loss(model(enc, dec[..., :N_U]), dec[..., N_U:])
            opt.zero_grad(set_to_none=True)
            loss.backward()
            nn.utils.clip_grad_norm_(model.parameters(), 1.0)
            opt.step()
            losses.append(loss.detach())
        return [float(v) for v in losses]

    lengths = [args.lengths[np.random.default_rng([args.seed, i]).integers(len(args.lengths))]
               for i in range(args.warmup + args.iterations)]
    for i in range(args.warmup):
        iteration(lengths[i])
    print(f"torch {torch.__version__}: {args.warmup} warm-up iterations done", file=sys.stderr)

    times, log_every = [], max(1, args.iterations // 10)
    start = time.perf_counter()
    for i, length in enumerate(lengths[args.warmup:], 1):
        t = time.perf_counter()
        losses = iteration(length)
        times.append(time.perf_counter() - t)
        if i % log_every == 0 or i == args.iterations:
            print(f"iteration {i}/{args.iterations}: L {length}, {times[-1]:.3f} s, loss "
                  + " ".join(f"{v:.4f}" for v in losses), file=sys.stderr)
    seconds = time.perf_counter() - start

    print(json.dumps({
        "framework": "torch", "torch": torch.__version__, "hidden": args.hidden, "mlp": args.mlp,
        "n_past": args.n_past, "batch": args.batch, "lengths": args.lengths, "instances": args.instances,
        "iterations": args.iterations, "threads": args.threads, "omp_wait_policy": os.environ["OMP_WAIT_POLICY"],
        "windows_per_s": round(args.batch * args.instances * args.iterations / seconds, 2),
        "median_iteration_s": round(statistics.median(times), 5),
        "mean_length": round(float(np.mean(lengths[args.warmup:])), 3),
    }))


if __name__ == "__main__":
    main()
