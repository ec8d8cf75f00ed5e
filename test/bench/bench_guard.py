"""Where the real-loop guard costs throughput (prints figures, asserts nothing).

Flies scenarios through the batch simulator's real loop (default: the harshest campaign
loop) with every ``Guard.apply`` call watched, and prints, per scenario and law:

* how often the guard changes an agent's command (share of agent-steps);
* how much it removes: the nominal speed lost (mean over every agent-step, and over the
  guarded ones), and the forward speed lost along the nominal command's direction;
* which constraints bind (a constraint the nominal command breaks): a neighbour ahead of
  the command's direction (within 60 deg), beside, behind, or a wall; for the binding
  pairs, the gap ``h`` and the share of the nominal approach it allows;
* the horizons the guard used (``max(p99 period, command_timeout)``).

    .venv/bin/python test/bench/bench_guard.py [--scenarios crowd paper_sim]
        [--laws modified vtube] [--loop "50 Hz"]
"""

from __future__ import annotations

import argparse
import tempfile
from collections import Counter
from dataclasses import replace
from pathlib import Path

import numpy as np

from vtube_agent import guard as guard_module
from vtube_msgs_py.scenario import load_scenario
from vtube_sim.batch import simulate
from vtube_sim.campaign import HARSHEST, LOOPS, _told

ROOT = Path(__file__).resolve().parents[2]


class Watch:
    """Wraps ``Guard.apply`` and keeps what each call changed."""

    def __init__(self):
        self.steps = 0
        self.guarded = 0
        self.removed = []  # |nominal| - |safe| of every agent-step [m/s]
        self.forward = []  # nominal direction . (nominal - safe) of every agent-step [m/s]
        self.binding = Counter()
        self.pair_share = []  # allowed approach / nominal approach of binding pairs
        self.pair_gap = []  # h of binding pairs [m]
        self.horizons = []
        self._apply = guard_module.Guard.apply

    def __enter__(self):
        watch = self

        def apply(guard, commands, lead, now=None, horizon=1e-3, inside=None,
                  uncertainty=None, active=None, candidates=None):
            safe = watch._apply(guard, commands, lead, now, horizon, inside, uncertainty,
                                active, candidates)
            watch.record(guard, np.asarray(commands, float).reshape(-1, 2), safe,
                         np.asarray(lead, float), lead if now is None else np.asarray(now),
                         np.broadcast_to(np.asarray(horizon, float), (len(safe),)),
                         inside, uncertainty, candidates)
            return safe

        guard_module.Guard.apply = apply
        return self

    def __exit__(self, *exc):
        guard_module.Guard.apply = self._apply

    def record(self, guard, nominal, safe, lead, now, horizon, inside, uncertainty,
               candidates):
        rows = len(nominal)
        uncert = np.zeros(len(lead)) if uncertainty is None else np.asarray(uncertainty)
        self.steps += rows
        self.horizons.extend(horizon.tolist())
        speed = np.linalg.norm(nominal, axis=1)
        self.removed.extend((speed - np.linalg.norm(safe, axis=1)).tolist())
        unit = nominal / np.maximum(speed, 1e-12)[:, None]
        self.forward.extend(((nominal - safe) * unit).sum(axis=1).tolist())
        changed = np.flatnonzero(np.abs(nominal - safe).max(axis=1) > 1e-9)
        self.guarded += changed.size
        pair_i, pair_j = (np.asarray(c) for c in candidates) if candidates is not None \
            else (np.array([], int), np.array([], int))
        r_s = guard.safety_radius
        for a in changed:
            for j in pair_j[pair_i == a]:
                d = lead[j] - lead[a]
                dist = np.linalg.norm(d)
                gap = min(dist, np.linalg.norm(now[j] - now[a])) - 2 * r_s - uncert[a] \
                    - uncert[j]
                lim = guard.gain * max(gap, 0.0) / (2 * horizon[a])
                approach = nominal[a] @ d / max(dist, 1e-9)
                if approach > lim + 1e-12:
                    cos = approach / max(speed[a], 1e-12)
                    self.binding["ahead" if cos > 0.5 else "beside"] += 1
                    self.pair_share.append(lim / approach)
                    self.pair_gap.append(gap)
            for leg in guard.legs if inside is None or inside[a] else ():
                e = leg[1] - leg[0]
                lam = np.clip((lead[a] - leg[0]) @ e / (e @ e), 0.0, 1.0)
                c = leg[0] + lam * e - lead[a]
                gap = np.linalg.norm(c) - r_s - uncert[a]
                if nominal[a] @ c / max(np.linalg.norm(c), 1e-9) > \
                        guard.gain * max(gap, 0.0) / horizon[a] + 1e-12:
                    self.binding["wall"] += 1

    def report(self) -> str:
        removed, forward = np.array(self.removed), np.array(self.forward)
        total = sum(self.binding.values()) or 1
        kinds = ", ".join(f"{k} {100 * v / total:.0f} %" for k, v in
                          self.binding.most_common())
        gap = np.array(self.pair_gap) if self.pair_gap else np.array([np.nan])
        share = np.array(self.pair_share) if self.pair_share else np.array([np.nan])
        return (f"guarded {100 * self.guarded / max(self.steps, 1):.1f} % of "
                f"{self.steps} agent-steps; speed removed {removed.mean():.3f} m/s on "
                f"average, {removed[removed > 1e-9].mean() if (removed > 1e-9).any() else 0:.3f}"
                f" when guarded; along the command {forward.mean():.3f} m/s\n"
                f"    binding constraints: {kinds}; binding pairs: gap median "
                f"{np.nanmedian(gap):.3f} m, allowed/asked approach median "
                f"{np.nanmedian(share):.2f}; horizon median {np.median(self.horizons):.3f} s")


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--scenarios", nargs="+", default=["crowd", "paper_sim", "neck"])
    parser.add_argument("--laws", nargs="+", default=["modified", "vtube"])
    parser.add_argument("--loop", default=HARSHEST, choices=[k for k in LOOPS if k != "ideal"])
    args = parser.parse_args(argv)
    loop = LOOPS[args.loop]
    print(f"loop: {args.loop}")
    for name in args.scenarios:
        scenario = load_scenario(ROOT / "config" / f"{name}.yaml")
        scenario = replace(scenario, agent=replace(scenario.agent, **_told(loop)))
        for law in args.laws:
            with tempfile.TemporaryDirectory() as tmp, Watch() as watch:
                s = simulate(scenario, Path(tmp) / "run", progress=False, law=law,
                             loop=replace(scenario.sim, **loop))
            print(f"{name} with {law}: done {s['completion_time']} s, min pair "
                  f"{s['min_pair_distance'] / (2 * scenario.safety_radius):.3f} x 2 r_s\n"
                  f"    {watch.report()}")


if __name__ == "__main__":
    main()
