"""Child processes of a bench run: the plant emulator and the motor driver.

Each child is started with ``--parent-pid`` (it arms ``PR_SET_PDEATHSIG``, so it dies with the bench)
and its stderr goes to a temp file that is quoted when it dies. :meth:`Children.stop` asks politely
(SIGTERM), then kills; no child outlives the run.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path


@dataclass
class Child:
    """One running child process."""

    name: str
    proc: subprocess.Popen
    stderr_path: Path

    def tail(self, n: int = 6) -> str:
        """The last lines the child wrote to stderr."""
        try:
            lines = self.stderr_path.read_text(errors="replace").strip().splitlines()
        except OSError:
            return ""
        return " | ".join(lines[-n:])

    def describe_exit(self) -> str:
        """'exited with code N' / 'killed by SIGNAL', plus its last stderr lines."""
        rc = self.proc.returncode
        how = f"killed by {signal.Signals(-rc).name}" if rc is not None and rc < 0 else f"exited with code {rc}"
        tail = self.tail()
        return f"{self.name} (pid {self.proc.pid}) {how}" + (f": {tail}" if tail else "")

    def describe_state(self) -> str:
        """The process state from /proc (e.g. 'stopped (SIGSTOP)', 'running'), 'unknown' elsewhere."""
        try:
            stat = Path(f"/proc/{self.proc.pid}/stat").read_text()
            code = stat[stat.rindex(")") + 2]
        except (OSError, ValueError, IndexError):
            return "unknown"
        return {"T": "stopped (SIGSTOP)", "t": "stopped (traced)", "R": "running", "S": "sleeping",
                "D": "in uninterruptible I/O", "Z": "zombie"}.get(code, code)


@dataclass
class Children:
    """The set of children of one run."""

    workdir: Path
    items: list[Child] = field(default_factory=list)

    def start(self, name: str, args: list[str], program: str | None = None) -> Child:
        """Start ``python ...args`` (or ``program ...args``, e.g. the C driver) as child ``name``."""
        err = self.workdir / f"{name}.stderr"
        with err.open("wb") as fh:
            # Own session: a terminal Ctrl-C reaches only the bench, which disables the driver before
            # it stops the children (PR_SET_PDEATHSIG still ties them to the bench).
            proc = subprocess.Popen([program or sys.executable, *args, "--parent-pid", str(os.getpid())],
                                    stdin=subprocess.DEVNULL, stdout=fh, stderr=fh, start_new_session=True)
        child = Child(name, proc, err)
        self.items.append(child)
        return child

    def get(self, name: str) -> Child | None:
        """The child called ``name``, if started."""
        return next((c for c in self.items if c.name == name), None)

    def dead(self) -> Child | None:
        """The first child that has exited, if any."""
        for c in self.items:
            if c.proc.poll() is not None:
                return c
        return None

    def stop(self, timeout_s: float = 5.0) -> None:
        """SIGTERM every child, wait up to ``timeout_s``, SIGKILL what is left, reap all."""
        for c in self.items:
            if c.proc.poll() is None:
                c.proc.send_signal(signal.SIGTERM)
                try:  # a frozen (SIGSTOPped) child only acts on SIGTERM once it runs again
                    c.proc.send_signal(signal.SIGCONT)
                except ProcessLookupError:
                    pass
        deadline = time.monotonic() + timeout_s
        for c in self.items:
            try:
                c.proc.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                c.proc.kill()
                c.proc.wait()


def make_workdir() -> Path:
    """A private temp directory for a run's child files."""
    return Path(tempfile.mkdtemp(prefix="sea-bench-"))
