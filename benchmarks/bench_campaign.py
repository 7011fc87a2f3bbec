"""Campaign throughput: the process back end and Ray on a local head, the same campaign, one run.

    python benchmarks/bench_campaign.py --scenes 1000            # the README's figures

Runs ``qpdual campaign TASK --scenes N --seed S --workers 2`` with ``--backend process``,
then starts a single-node Ray head bound to 127.0.0.1 (checked in its output) and runs the
same command with ``--backend ray --address 127.0.0.1:PORT``; prints wall time, scenes per
second, the ratio, and whether the two summaries agree (every figure but the timings).
The head is stopped afterwards (its whole session, by process group).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

TIMING_KEYS = ("wall_time_s", "tick_time", "backend", "workers", "ray_address", "interrupted")


def _campaign(args: argparse.Namespace, out: Path, *extra: str) -> tuple[dict, float]:
    command = [sys.executable, "-m", "qpdual", "campaign", args.task, "--scenes", str(args.scenes),
               "--seed", str(args.seed), "--workers", "2", "--library", args.library, "--out", str(out),
               "--quiet", *extra]
    start = time.perf_counter()
    subprocess.run(command, check=True, stdout=subprocess.DEVNULL)
    wall = time.perf_counter() - start
    return json.loads((out / "summary.json").read_text()), wall


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _comparable(summary: dict) -> dict:
    return {k: v for k, v in summary.items() if k not in TIMING_KEYS}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--task", default="pick_and_place_obstacle")
    parser.add_argument("--scenes", type=int, default=1000)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--library", default="qpdual-skills")
    args = parser.parse_args(argv)
    subprocess.run([sys.executable, "-c", f"from qpdual.skills.bundled import ensure_library; "
                    f"from qpdual.sim.runner import task_skill_names; from qpdual.sim.tasks import load_task; "
                    f"ensure_library({args.library!r}, task_skill_names(load_task({args.task!r})))"], check=True)
    folder = Path(tempfile.mkdtemp(prefix="bench_campaign_"))
    process, process_wall = _campaign(args, folder / "process")
    port = _free_port()
    env = dict(os.environ, RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER="0")
    ray = str(Path(sys.executable).with_name("ray"))
    head = subprocess.Popen([ray, "start", "--head", "--block", "--node-ip-address", "127.0.0.1", "--port", str(port),
                             "--disable-usage-stats", "--num-cpus", "2", "--include-dashboard=false"],
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            start_new_session=True)
    try:
        lines = []
        while True:
            line = head.stdout.readline()
            lines.append(line)
            if not line or "Ray runtime started" in line or "--block" in line:
                break
        started = "".join(lines)
        if "127.0.0.1" not in started:
            raise SystemExit(f"the Ray head did not report a loopback address:\n{started}")
        ray_summary, ray_wall = _campaign(args, folder / "ray", "--backend", "ray", "--address", f"127.0.0.1:{port}")
    finally:
        os.killpg(head.pid, signal.SIGTERM)
        try:
            head.wait(10)
        except subprocess.TimeoutExpired:
            os.killpg(head.pid, signal.SIGKILL)
    same = _comparable(process) == _comparable(ray_summary)
    n = args.scenes
    p_wall, r_wall = process["wall_time_s"], ray_summary["wall_time_s"]
    print(f"campaign {args.task}, {n} scenes, seed {args.seed}, 2 workers (Ray head on 127.0.0.1, 2 CPUs)")
    print("| back end | campaign wall | scenes/s | whole command |")
    print("|---|---|---|---|")
    print(f"| process | {p_wall:.0f} s | {n / p_wall:.2f} | {process_wall:.0f} s |")
    print(f"| ray (local head) | {r_wall:.0f} s | {n / r_wall:.2f} | {ray_wall:.0f} s |")
    print(f"ray / process wall time: {r_wall / p_wall:.2f}; summaries identical but timings: {same}; "
          f"success {process['feasible']['successes']}/{process['feasible']['scenes']}")
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
