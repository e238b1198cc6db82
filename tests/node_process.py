"""Helper: a ROS node (or any python -m module) in a child process, output kept for assertions."""

import os
import signal
import subprocess
import sys
import time


class NodeProcess:
    """A node started with `python -m module`; output collected to a file for assertions."""

    def __init__(self, module: str, *args: str, log_path, env: dict | None = None):
        """module: a dotted module name (run with -m) or the path of a .py script; env: extra variables."""
        self.log_path = log_path
        self._log = open(log_path, "wb")
        target = [module] if module.endswith(".py") else ["-m", module]
        self.proc = subprocess.Popen(
            [sys.executable, *target, *args],
            stdout=self._log,
            stderr=subprocess.STDOUT,
            env={**os.environ, **(env or {})},
        )

    def output(self) -> str:
        return self.log_path.read_text(errors="replace")

    def wait_for_output(self, text: str, timeout_s: float = 90.0) -> None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if text in self.output():
                return
            if self.proc.poll() is not None:
                raise AssertionError(
                    f"process exited ({self.proc.returncode}) before printing {text!r}:\n{self.output()}"
                )
            time.sleep(0.1)
        raise AssertionError(f"{text!r} not printed within {timeout_s} s:\n{self.output()}")

    def stop(self) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)  # as Ctrl-C
            try:
                self.proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=10)
        self._log.close()
        return self.proc.returncode
