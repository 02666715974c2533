"""What the results scripts say about the machine they ran on."""

from __future__ import annotations

from pathlib import Path


def cpu_model() -> str:
    """The CPU's model name (/proc/cpuinfo; "unknown CPU" elsewhere). Step times differ 2-3x
    between the machines these tables come from, and the closed loops that amplify rounding can
    end differently on another CPU (docs/mpc.md, "The supervisor")."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return "unknown CPU"
