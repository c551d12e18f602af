"""The TOPP backends side by side and the tridiag backend's time against K, from one bench run.

    opvc bench --json > bench.json
    python examples/topp_scaling.py bench.json [OUT_DIR]

writes OUT_DIR/results/topp_bench.json (the bench's "topp" section with the command line, the
commit and the date at its top) and OUT_DIR/topp_scaling.png (cold solve time and time per grid
interval against K, log-log; iterations annotated). OUT_DIR defaults to docs/. Timings are wall
clock on the machine that ran the bench: noisy on a shared machine.
"""

from __future__ import annotations

import datetime
import json
import subprocess
import sys
from pathlib import Path

import matplotlib
import matplotlib.ticker

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def commit() -> str:
    try:
        return subprocess.run(["git", "-C", str(ROOT), "rev-parse", "HEAD"], capture_output=True,
                              text=True, timeout=30).stdout.strip() or "unknown"
    except OSError:
        return "unknown"


def main(argv: list[str]) -> int:
    if not argv:
        print("usage: python examples/topp_scaling.py BENCH.json [OUT_DIR]", file=sys.stderr)
        return 2
    bench = json.loads(Path(argv[0]).read_text())
    topp = bench["topp"]
    out = Path(argv[1]) if len(argv) > 1 else ROOT / "docs"
    (out / "results").mkdir(parents=True, exist_ok=True)
    record = {"command": "opvc bench --json", "commit": commit(),
              "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
              "topp": topp}
    (out / "results" / "topp_bench.json").write_text(json.dumps(record, indent=1) + "\n")
    sc = topp["scaling"]
    K = [r["K"] for r in sc]
    t = [1e3 * r["cold_s"] for r in sc]
    per = [1e6 * r["cold_s"] / r["K"] for r in sc]
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 4))
    ax1.loglog(K, t, "o-", label="tridiag (cold solve)")
    be = topp.get("backends", {})
    for name, style in (("toppra", "s"), ("fatrop", "^"), ("generated", "v")):
        if name in be:
            ax1.loglog([topp["K"]], [1e3 * be[name]["cold_s"]], style, label=f"{name} (K = {topp['K']})")
    for k, tt, r in zip(K, t, sc):
        ax1.annotate(f"{r['iterations']} it", (k, tt), textcoords="offset points", xytext=(4, -12),
                     fontsize=8)
    ax1.set_xlabel("K (grid intervals)")
    ax1.set_ylabel("solve time [ms]")
    ax1.legend(fontsize=8)
    ax1.grid(True, which="both", alpha=0.3)
    ax2.semilogx(K, per, "o-")
    ax2.set_ylim(0, 1.2 * max(per))
    ax2.set_xlabel("K (grid intervals)")
    ax2.set_ylabel("time per interval [µs]")
    ax2.set_title(f"max/min = {max(per) / min(per):.2f}", fontsize=10)
    ax2.grid(True, which="both", alpha=0.3)
    for ax in (ax1, ax2):
        ax.set_xticks(K)
        ax.set_xticklabels([str(k) for k in K])
        ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
    fig.suptitle("TOPP on the cylinder: the tridiag backend against K (opvc bench)", fontsize=11)
    fig.tight_layout()
    fig.savefig(out / "topp_scaling.png", dpi=110)
    print(f"wrote {out / 'results' / 'topp_bench.json'} and {out / 'topp_scaling.png'}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
