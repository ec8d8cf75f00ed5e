"""Child processes of a run: started with their logs, watched, stopped in order, and
measured (CPU and peak memory from /proc). No ROS imports.

Room: process supervision.
"""

from __future__ import annotations

import ctypes
import os
import signal
import subprocess
import time
from dataclasses import dataclass
from pathlib import Path

#: How long a child may take to exit after SIGINT, and after SIGTERM [s].
GRACE = 5.0
#: Tries, and the wait between them [s], to lower a child's autogroup while the kernel's
#: once-per-100-ms limit refuses it (see :func:`_lower_priority`).
AUTOGROUP_TRIES, AUTOGROUP_RETRY = 30, 0.11


def _set_pdeathsig() -> None:
    """In the child: receive SIGTERM when the launcher dies (Linux), so nothing is orphaned."""
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except OSError:
        pass


def _lower_priority(steps: int) -> None:
    """In the child (its own session, ``start_new_session``): ``steps`` nice steps lower,
    for its own threads and for its session's autogroup.

    Why both: where the kernel groups processes by session (``sched_autogroup``, on by
    default in most distributions, and on these machines), the scheduler shares the CPU
    between sessions' groups first, and a thread's nice acts only within its group. Every
    child has a session of its own, so agents at nice 5 still had the weight of the sim:
    in a 100-agent run the sim's main thread waited for a core 55 % of the time and ran
    34 %, and stood still for up to 0.8 s. The group's nice is ``/proc/self/autogroup``;
    anyone may raise their own (lower their priority), without CAP_SYS_ADMIN at most once
    per 100 ms on the whole machine, so a refusal (EAGAIN) is tried again. If it cannot be
    done, the child says so in its log."""
    os.nice(steps)
    if autogroup_nice(os.getpid()) is None:  # in no autogroup: the nice above is all there is
        return
    group = Path("/proc/self/autogroup")
    reason = f"busy {AUTOGROUP_TRIES} times"
    for _ in range(AUTOGROUP_TRIES):
        try:
            group.write_text(str(steps))
            return
        except BlockingIOError:  # another process changed one less than 100 ms ago
            time.sleep(AUTOGROUP_RETRY)
        except OSError as exc:
            reason = str(exc)
            break
    os.write(2, f"vtube: could not lower this process's autogroup by {steps} nice steps "
                f"({reason}): its nice acts only within its session\n".encode())


def stat_fields(pid: int) -> list[str] | None:
    """A process's /proc stat fields from its state (field 3) on; None once it is gone."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    return stat.rsplit(")", 1)[1].split()


def cpu_time(fields: list[str]) -> float:
    """CPU time used (user + system) [s] from a process's stat fields."""
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def autogroup_nice(pid: int) -> int | None:
    """The nice value of a process's autogroup; None where it is in none: a kernel without
    autogroups has no file, and the file is empty for a process in the root group (one
    whose session has not been started since boot, as on a CI runner; a child that starts
    a session of its own gets a group of its own). The file reads ``/autogroup-730 nice 0``."""
    try:
        return parse_autogroup(Path(f"/proc/{pid}/autogroup").read_text())
    except OSError:
        return None


def parse_autogroup(text: str) -> int | None:
    """The nice value in a ``/proc/<pid>/autogroup`` text (None if it names no group)."""
    words = text.split()
    return int(words[2]) if len(words) == 3 and words[1] == "nice" else None


@dataclass
class Child:
    """A supervised process."""

    name: str
    process: subprocess.Popen
    critical: bool  # its crash ends the run
    stopping: bool = False

    def crashed(self) -> bool:
        code = self.process.poll()
        return code is not None and not (self.stopping and code in (0, -signal.SIGINT,
                                                                    -signal.SIGTERM))


class Supervisor:
    """Starts children with logs in ``logs``, and stops them in order."""

    def __init__(self, env: dict, logs: Path):
        self.env, self.logs = env, logs
        self.children: list[Child] = []
        logs.mkdir(parents=True, exist_ok=True)

    def start(self, name: str, cmd: list[str], critical: bool = True, nice: int = 0) -> Child:
        """Start ``cmd`` with its log, ``nice`` steps below this process's priority."""
        log = open(self.logs / f"{name}.log", "wb")  # noqa: SIM115 (kept open for the child)

        def in_child():
            _set_pdeathsig()
            if nice:
                _lower_priority(nice)
        process = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=self.env,
                                   stdin=subprocess.DEVNULL, start_new_session=True,
                                   preexec_fn=in_child)
        log.close()
        child = Child(name, process, critical)
        self.children.append(child)
        return child

    def stop(self, children: list[Child]) -> None:
        """SIGINT, wait, SIGTERM, wait, SIGKILL."""
        for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGKILL):
            alive = [c for c in children if c.process.poll() is None]
            if not alive:
                return
            for c in alive:
                c.stopping = True
                c.process.send_signal(sig)
            deadline = time.monotonic() + GRACE
            while time.monotonic() < deadline and any(c.process.poll() is None for c in alive):
                time.sleep(0.05)

    def crashed(self) -> list[Child]:
        return [c for c in self.children if c.crashed()]

    def _stat(self) -> list[tuple[Child, list[str]]]:
        """Each live child with its /proc stat fields (see :func:`stat_fields`)."""
        return [(c, f) for c in self.children
                if (f := stat_fields(c.process.pid)) is not None]

    def cpu_seconds(self) -> dict:
        """CPU time used so far by each live child [s], from /proc."""
        return {c.name: cpu_time(f) for c, f in self._stat()}

    def usage(self, since: dict, wall: float) -> dict:
        """Per live child: CPU since the ``since`` snapshot as a share of one core over
        ``wall`` seconds [%], peak resident memory [MiB], niceness and its autogroup's
        (None without autogroups)."""
        out = {}
        for child, fields in self._stat():
            try:
                status = Path(f"/proc/{child.process.pid}/status").read_text()
            except OSError:
                continue
            hwm = next((int(line.split()[1]) for line in status.splitlines()
                        if line.startswith("VmHWM:")), 0)
            cpu = cpu_time(fields) - since.get(child.name, 0.0)
            out[child.name] = {"cpu_percent": round(100.0 * cpu / max(wall, 1e-9), 2),
                               "peak_rss_mib": round(hwm / 1024.0, 1),
                               "nice": int(fields[16]),
                               "autogroup_nice": autogroup_nice(child.process.pid)}
        return out
