"""The live fault matrix: faults done to a running graph (``vtube-launch``), judged on the
sim's ground truth over the whole flight, every body included (prints a table, asserts
nothing).

Cells (each its own run, its own ROS domain):

* ``front`` / ``back``: the agent process of the front (back) row killed (SIGKILL) ``--at``
  seconds after go, on the sim clock as fast as lockstep allows;
* ``restart``: the process of one agent killed, then started again with its own command
  line 2 s later, on the wall clock: it rejoins from the latched tube, command and exit
  area;
* ``sim_stop``: the sim stopped for 1 s (SIGSTOP, SIGCONT), on the wall clock;
* ``tube_server``: the tube server killed after go, on the sim clock.

For each: the smallest pair distance and wall distance over the whole flight (against
``2 r_s`` and ``r_s``), samples inside, how many living agents arrived, who never did and
why, and the launcher's lines about the fault, with when it said them.

    .venv/bin/python test/bench/bench_faults.py
    .venv/bin/python test/bench/bench_faults.py --cells front back --scenario config/crowd.yaml
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from procs import children  # noqa: E402

from vtube_msgs_py.scenario import load_scenario  # noqa: E402

LAUNCH = [sys.executable, "-m", "vtube_bringup.launch"]
CELLS = ("front", "back", "restart", "sim_stop", "tube_server")


def _rows(scenario, size: int) -> tuple[list[str], list[str]]:
    """The front and back rows: the first and the last process of agents by progress
    along the tube at the start (processes host ``size`` agents in the scenario's
    order)."""
    progress = scenario.tube.progress(scenario.positions)
    groups = [list(range(i, min(i + size, scenario.n_agents)))
              for i in range(0, scenario.n_agents, size)]
    groups.sort(key=lambda g: -float(np.mean(progress[g])))
    names = scenario.names
    return [names[i] for i in groups[0]], [names[i] for i in groups[-1]]


def _start(path: Path, out: Path, clock: str, size: int, duration: float):
    cmd = [*LAUNCH, str(path), "--out", str(out), "--clock", clock,
           "--agents-per-process", str(size), "--duration", str(duration)]
    if clock == "sim":
        cmd += ["--real-time-factor", "0"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            text=True)
    lines: list[tuple[float, str]] = []
    threading.Thread(target=lambda: lines.extend((time.monotonic(), x.rstrip())
                                                 for x in proc.stderr), daemon=True).start()
    return proc, lines


def _wait_for(lines, text: str, timeout: float = 180.0) -> float:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        for at, line in list(lines):
            if text in line:
                return at
        time.sleep(0.05)
    raise TimeoutError(f"no line with {text!r}")


def _flown(lines) -> float:
    """Simulated seconds since go, from the newest progress line."""
    for _, line in reversed(list(lines)):
        if line.startswith("[") and " s]" in line:
            return float(line[1:].split(" s]")[0])
    return 0.0


def _wait_flown(lines, t: float, timeout: float = 300.0) -> None:
    end = time.monotonic() + timeout
    while _flown(lines) < t and time.monotonic() < end:
        time.sleep(0.05)


def _pid(proc, needle: str) -> int:
    return next(pid for pid, cmd in children(proc.pid) if needle in cmd)


def run_cell(cell: str, path: Path, out: Path, size: int, at: float,
             duration: float) -> dict:
    scenario = load_scenario(path)
    front, back = _rows(scenario, size)
    clock = "wall" if cell in ("restart", "sim_stop") else "sim"
    if cell == "restart":
        size = 1
    proc, lines = _start(path, out, clock, size, duration)
    fault_at = None
    try:
        _wait_for(lines, "ready after")
        _wait_flown(lines, at)
        if cell in ("front", "back"):
            victim = _pid(proc, f"--names {' '.join(front if cell == 'front' else back)}"
                          if size > 1 else f"__node:={(front if cell == 'front' else back)[0]}")
            fault_at = time.monotonic()
            os.kill(victim, signal.SIGKILL)
        elif cell == "restart":
            name = front[0]
            victim = _pid(proc, f"__node:={name}")
            cmd = Path(f"/proc/{victim}/cmdline").read_bytes().split(b"\0")[:-1]
            env = dict(x.split("=", 1) for x in
                       Path(f"/proc/{victim}/environ").read_bytes().decode().split("\0") if x)
            fault_at = time.monotonic()
            os.kill(victim, signal.SIGKILL)
            time.sleep(2.0)
            log = open(out / "logs" / f"{name}.restarted.log", "wb")  # noqa: SIM115
            subprocess.Popen([c.decode() for c in cmd], env=env, stdout=log,
                             stderr=subprocess.STDOUT, start_new_session=True)
        elif cell == "sim_stop":
            victim = _pid(proc, "vtube_sim.sim_node")
            fault_at = time.monotonic()
            os.kill(victim, signal.SIGSTOP)
            time.sleep(1.0)
            os.kill(victim, signal.SIGCONT)
        elif cell == "tube_server":
            victim = _pid(proc, "vtube_tube_server.node")
            fault_at = time.monotonic()
            os.kill(victim, signal.SIGKILL)
        proc.wait(timeout=duration * 20 + 300)
    finally:
        if proc.poll() is None:
            proc.kill()
        if cell == "restart":
            subprocess.run(["pkill", "-f", f"__node:={front[0]}"], check=False)
    summary = json.loads((out / "summary.json").read_text())
    told = [(at_ - fault_at, line) for at_, line in lines
            if fault_at is not None and at_ >= fault_at and line.startswith("vtube-launch: ")
            and any(w in line for w in ("dead:", "exited", "is back", "commands again",
                                        "poses stopped", "poses are back"))]
    return {"cell": cell, "clock": clock, "summary": summary, "told": told}


def _f(x, d=3):
    return "-" if x is None else f"{x:.{d}f}"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--scenario", type=Path, default=Path("config/paper_sim_park.yaml"),
                        help="for front and back (default config/paper_sim_park.yaml)")
    parser.add_argument("--small", type=Path, default=Path("config/lab_park.yaml"),
                        help="for restart, sim_stop, tube_server (default "
                             "config/lab_park.yaml)")
    parser.add_argument("--cells", nargs="+", choices=CELLS, default=list(CELLS))
    parser.add_argument("--agents-per-process", type=int, default=5)
    parser.add_argument("--at", type=float, default=15.0,
                        help="front and back: the kill, seconds after go (default 15)")
    args = parser.parse_args(argv)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for cell in args.cells:
            big = cell in ("front", "back")
            path = args.scenario if big else args.small
            r = run_cell(cell, path, Path(tmp) / cell, args.agents_per_process if big else 1,
                         args.at if big else 5.0, load_scenario(path).duration)
            rows.append(r)
            s = r["summary"]
            r_s = s["safety_radius"]
            dead = {n for n, w in s["never_arrived"].items() if w.startswith("dead")}
            stuck = {n: w for n, w in s["never_arrived"].items() if n not in dead}
            living = s["agents"] - len(dead)
            print(f"{cell:12} {path.stem:15} {r['clock']:4}  flight pair "
                  f"{_f(s['flight_min_pair_distance'] / (2 * r_s))} x 2 r_s, walls "
                  f"{_f(s['flight_min_boundary_distance'] / r_s)} x r_s, inside "
                  f"{s['flight_pair_violation_samples']}/{s['flight_boundary_violation_samples']}"
                  f", living arrived {living - len(stuck)}/{living}, ended at "
                  f"{_f(s['duration'], 1)} s; {stuck or 'every living agent arrived'}",
                  flush=True)
            for delay, line in r["told"]:
                print(f"    +{delay:5.2f} s wall: {line}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
