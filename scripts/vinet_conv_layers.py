"""VI-Net's convolutions in PyTorch beside dualpose's: every shape of the batch-1 forward that
`dualpose bench vinet --json FILE` timed (its `infer_convolutions`), run as the same float32
`F.conv2d` (the batch of two holding both SPA-SConv passes, padded input, 3x3 kernel, its
stride) on the same threads, median of --iters runs after a warm-up.

    python3 scripts/vinet_conv_layers.py runs/vinet-cost/vinet-paper-ts.json [--threads 2]
"""

import argparse
import json
import time

import torch
import torch.nn.functional as F


def median_ms(f, iters):
    f()
    times = []
    for _ in range(iters):
        start = time.perf_counter()
        f()
        times.append(time.perf_counter() - start)
    times.sort()
    return 1e3 * times[len(times) // 2]


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("json")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--iters", type=int, default=20)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    record = json.load(open(args.json))
    print(f"VI-Net {record['config']}, batch-1 forward: {record['infer_ms_per_instance']:.1f} ms in dualpose")
    print("| C_in | C_out | padded side | stride | count | dualpose ms | PyTorch ms | dualpose / PyTorch |")
    print("|---|---|---|---|---|---|---|---|")
    totals = [0.0, 0.0]
    for s in record["infer_convolutions"]:
        x = torch.randn(2, s["c_in"], s["side"], s["side"])
        w = torch.randn(s["c_out"], s["c_in"], 3, 3)
        with torch.no_grad():
            one = median_ms(lambda: F.conv2d(x, w, stride=s["stride"]), args.iters)
        ours, theirs = s["ms"], one * s["count"]
        totals[0] += ours
        totals[1] += theirs
        print(f"| {s['c_in']} | {s['c_out']} | {s['side']} | {s['stride']} | {s['count']} | "
              f"{ours:.2f} | {theirs:.2f} | {ours / theirs:.2f} |")
    print(f"| all | | | | | {totals[0]:.1f} | {totals[1]:.1f} | {totals[0] / totals[1]:.2f} |")


if __name__ == "__main__":
    main()
