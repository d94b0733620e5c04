"""How much of the machine's cores a `goid train` run leaves idle: `/proc/stat`'s idle share, window by window.

One `goid train` subprocess (loopback DDS, its own domain), alone on the machine. Every second the
machine's CPU ticks are read; the idle share of a window is its idle + iowait ticks over all ticks
(steal included), so 0.10 on 2 cores is 0.2 of a core unused. Printed per window of `--window`
seconds, with the median over the windows that fall wholly between `--skip-start` seconds after the
start and `--skip-end` seconds before the end (the run's start-up and its figures, which leave a
core idle by design). What idle there is while a run trains is what a lever that runs beside it
(a coverage measurement overlapping the next iteration) could fill at best.

    .venv/bin/python bench/idle_share.py --env point_mass_multipath --iterations 40 --value-baseline linear \\
        [--json results/idle_share_point_mass.json]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from goid_curriculum.common.cores import cpu_idle_times, tick_share
from goid_curriculum.common.tasks import TASKS
from goid_curriculum.ros import loopback_env

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", choices=sorted(TASKS), default="point_mass_multipath")
    parser.add_argument("--value-baseline", choices=("mlp", "linear"), default="linear")
    parser.add_argument("--iterations", type=int, default=40)
    parser.add_argument("--window", type=float, default=10.0, help="seconds per reported window")
    parser.add_argument("--skip-start", type=float, default=15.0, help="seconds of start-up left out of the median")
    parser.add_argument("--skip-end", type=float, default=10.0, help="seconds before exit left out (figures)")
    parser.add_argument("--domain", type=int, default=211, help="DDS domain id of the run")
    parser.add_argument("--json", type=Path, help="also write the numbers here")
    args = parser.parse_args()
    if cpu_idle_times() is None:
        sys.exit("idle_share: this machine has no /proc/stat to read CPU ticks from; run it on Linux")

    run_dir = Path(tempfile.mkdtemp(prefix="goid-idle-share-")) / "run"
    command = [sys.executable, "-m", "goid_curriculum.cli.main", "train", "--env", args.env,
               "--iterations", str(args.iterations), "--value-baseline", args.value_baseline, "--out", str(run_dir)]
    start = time.monotonic()
    process = subprocess.Popen(command, env={**os.environ, **loopback_env(args.domain)}, cwd=ROOT,
                               stdout=subprocess.DEVNULL)
    seconds: list[tuple[float, tuple[int, int]]] = [(0.0, cpu_idle_times())]
    while process.poll() is None:
        time.sleep(1.0)
        seconds.append((time.monotonic() - start, cpu_idle_times()))
    wall = time.monotonic() - start
    if process.returncode != 0:
        sys.exit(f"idle_share: goid train exited {process.returncode}; its run is in {run_dir}")

    windows = []
    edge = 0.0
    while edge < wall:
        inside = [ticks for t, ticks in seconds if edge <= t <= edge + args.window]
        if len(inside) >= 2:
            windows.append({"from_s": round(edge, 1), "to_s": round(min(edge + args.window, wall), 1),
                            "idle_share": tick_share(inside[0], inside[-1])})
        edge += args.window
    training = [w["idle_share"] for w in windows
                if w["from_s"] >= args.skip_start and w["to_s"] <= wall - args.skip_end]
    whole = tick_share(seconds[0][1], seconds[-1][1])
    print(f"{args.env}, value_baseline {args.value_baseline}: {args.iterations} iterations in {wall:.1f} s, "
          f"{os.cpu_count()} cores")
    for w in windows:
        print(f"  {w['from_s']:6.1f}-{w['to_s']:6.1f} s: idle {100 * w['idle_share']:5.1f} %")
    median = statistics.median(training) if training else None
    print(f"  idle share: whole run {100 * whole:.1f} %, while it trains (median of {len(training)} windows) "
          + (f"{100 * median:.1f} %" if median is not None else "no whole window; run more iterations"))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        record = {"env": args.env, "value_baseline": args.value_baseline, "iterations": args.iterations,
                  "cores": os.cpu_count(), "wall_s": wall, "idle_share_whole": whole,
                  "idle_share_training_median": median, "windows": windows}
        args.json.write_text(json.dumps(record, indent=2) + "\n")
        print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
