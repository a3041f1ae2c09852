"""The machine and the hour of a measurement, to print beside any absolute time (imports nothing heavy)."""

from __future__ import annotations

import os
import subprocess
import time


def machine() -> str:
    """lscpu's model name, the cores, the local date and time and the load average: 'Intel(R) Xeon(R) ..., 2 cores,
    2026-12-15 08:00 UTC, load 0.31' (and a word if Python writes no bytecode, which slows every start)."""
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True, check=True).stdout
        model = next(line.split(":", 1)[1].strip() for line in out.splitlines() if line.startswith("Model name"))
    except (OSError, subprocess.CalledProcessError, StopIteration):
        model = "unknown CPU"
    load = f", load {os.getloadavg()[0]:.2f}" if hasattr(os, "getloadavg") else ""
    compiled = ("; PYTHONDONTWRITEBYTECODE is set, so a fresh process compiles dwl's modules again (about 0.1 s)"
                if os.environ.get("PYTHONDONTWRITEBYTECODE") else "")
    return f"{model}, {os.cpu_count()} cores, {time.strftime('%Y-%m-%d %H:%M %Z')}{load}{compiled}"
