"""Benchmark: forward+backward time of the chunked SSD scan vs the step-by-step recurrence vs multi-head
self-attention at the same width, over sequence lengths; fits the log-log scaling exponent.

    python bench/ssd.py                      # L in {256, 1024, 4096, 16384}, 2 threads
    python bench/ssd.py --lengths 256 1024 --max-recurrent-len 1024 --repeats 1   # quick

Writes bench/results/ssd.json. The recurrence is measured up to --max-recurrent-len and extrapolated
linearly (it is exactly O(L): one fixed-size step per token) beyond; the JSON marks which values are measured.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time

import numpy as np
import torch
from tqdm import tqdm

sys.path.insert(0, os.path.abspath(os.path.join(os.path.dirname(__file__), "..")))
from pie_agent.model.ssd import ssd_chunked, ssd_recurrent  # noqa: E402


def _ssd_inputs(L, heads, headdim, dstate, batch):
    x = torch.randn(batch, L, heads, headdim, requires_grad=True)
    dt = (torch.rand(batch, L, heads) * 0.1 + 1e-3).requires_grad_()
    A = (-torch.rand(heads) * 4 - 0.5).requires_grad_()
    B = torch.randn(batch, L, 1, dstate, requires_grad=True)
    C = torch.randn(batch, L, 1, dstate, requires_grad=True)
    D = torch.ones(heads, requires_grad=True)
    return x, dt, A, B, C, D


def _run_once(fn):
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def _summary(times):
    """On a shared CPU the minimum is the least contended estimate; the median is kept as well."""
    return min(times), statistics.median(times)


def _slope(lengths, seconds):
    if len(lengths) < 2:
        return None
    return float(np.polyfit(np.log(lengths), np.log(seconds), 1)[0])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--lengths", type=int, nargs="+", default=[256, 1024, 4096, 16384])
    ap.add_argument("--max-recurrent-len", type=int, default=4096, help="longest L the recurrence is run at")
    ap.add_argument("--max-attention-len", type=int, default=16384, help="longest L attention is run at")
    ap.add_argument("--heads", type=int, default=4)
    ap.add_argument("--headdim", type=int, default=64)
    ap.add_argument("--dstate", type=int, default=128)
    ap.add_argument("--chunk-size", type=int, default=64)
    ap.add_argument("--batch", type=int, default=1)
    ap.add_argument("--repeats", type=int, default=5, help="interleaved rounds")
    ap.add_argument("--slow-repeats", type=int, default=2,
                    help="rounds that also run the recurrence and the L > 4096 cases")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "results", "ssd.json"))
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    width = args.heads * args.headdim
    attention = torch.nn.MultiheadAttention(width, args.heads, batch_first=True)

    # Interleaved rounds (every length once per round) so that a burst of load from other processes
    # hits all lengths alike instead of distorting one of them; each case is warmed up once first.
    cases = {}
    for L in args.lengths:
        x, dt, A, B, C, D = _ssd_inputs(L, args.heads, args.headdim, args.dstate, args.batch)
        tokens = torch.randn(args.batch, L, width, requires_grad=True)
        cases[("chunked", L)] = (lambda x=x, dt=dt, A=A, B=B, C=C, D=D:
                                 ssd_chunked(x, dt, A, B, C, args.chunk_size, D=D).sum().backward())
        if L <= args.max_attention_len:
            cases[("attention", L)] = (lambda t=tokens:
                                       attention(t, t, t, need_weights=False)[0].sum().backward())
        if L <= args.max_recurrent_len:  # seconds per call: no warm-up, a single run per round
            cases[("recurrent", L)] = lambda x=x, dt=dt, A=A, B=B, C=C, D=D: (
                ssd_recurrent(x, dt, A, B, C, D=D).sum().backward())
    times = {key: [] for key in cases}
    for key, fn in cases.items():
        if key[0] != "recurrent":
            fn()
    for round_idx in tqdm(range(args.repeats), desc="rounds"):
        for key, fn in cases.items():
            slow = key[1] > 4096 or key[0] == "recurrent"
            if slow and round_idx >= args.slow_repeats:
                continue
            times[key].append(_run_once(fn))

    rows = []
    for L in args.lengths:
        row = {"L": L}
        for method in ("chunked", "recurrent", "attention"):
            if (method, L) in times:
                row[f"{method}_s"], row[f"{method}_median_s"] = _summary(times[(method, L)])
                row[f"{method}_runs"] = len(times[(method, L)])
        if "recurrent_s" in row:
            row["recurrent_measured"] = True
        rows.append(row)
        print(json.dumps(row))

    measured = [r for r in rows if r.get("recurrent_measured")]
    if measured:  # linear extrapolation from the longest measured length
        ref = measured[-1]
        for r in rows:
            if "recurrent_s" not in r:
                r["recurrent_s"], r["recurrent_measured"] = ref["recurrent_s"] * r["L"] / ref["L"], False
    for r in rows:
        if "recurrent_s" in r:
            r["speedup_vs_recurrent"] = r["recurrent_s"] / r["chunked_s"]
        if "attention_s" in r:
            r["speedup_vs_attention"] = r["attention_s"] / r["chunked_s"]

    def exponent(key, only_measured=False, min_len=0):
        pts = [(r["L"], r[key]) for r in rows if key in r and r["L"] >= min_len
               and (not only_measured or r.get("recurrent_measured"))]
        return _slope([p[0] for p in pts], [p[1] for p in pts])

    result = {
        "config": {
            "heads": args.heads, "headdim": args.headdim, "width": width, "dstate": args.dstate, "ngroups": 1,
            "chunk_size": args.chunk_size, "batch": args.batch, "threads": args.threads, "dtype": "float32",
            "timing": f"forward+backward seconds, min (and median) over {args.repeats} interleaved rounds after a "
                      f"warm-up; {args.slow_repeats} rounds for L > 4096 and for the recurrence (not warmed up)",
            "attention": "nn.MultiheadAttention self-attention, need_weights=False",
        },
        "machine": {"platform": platform.platform(), "cpu_count": os.cpu_count(), "torch": torch.__version__,
                    "load_average_1_5_15min_at_end": list(os.getloadavg())},
        "rows": rows,
        "scaling_exponent": {"chunked": exponent("chunked_s"),
                             "chunked_L>=1024": exponent("chunked_s", min_len=1024),
                             "recurrent_measured": exponent("recurrent_s", only_measured=True),
                             "attention": exponent("attention_s"),
                             "attention_L>=1024": exponent("attention_s", min_len=1024)},
    }
    os.makedirs(os.path.dirname(args.out), exist_ok=True)
    with open(args.out, "w") as f:
        json.dump(result, f, indent=2)
    print(json.dumps(result["scaling_exponent"]))
    for r in rows:
        print(f"L={r['L']:6d} chunked {r['chunked_s']:.4f}s  recurrent {r.get('recurrent_s', float('nan')):.3f}s"
              f"{'' if r.get('recurrent_measured', True) else ' (extrapolated)'}  attention "
              f"{r.get('attention_s', float('nan')):.4f}s  "
              f"speedup vs recurrence {r.get('speedup_vs_recurrent', 0):.1f}x")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
