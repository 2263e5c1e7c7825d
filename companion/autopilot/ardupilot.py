"""A stock ArduCopter SITL as a child process: where it is, how it is started and stopped,
and the parameters it starts with. No MAVLink here (see guided.py).

The build (../shared/sitl/ardupilot, see its PROVENANCE.md) ships `run-arducopter MODEL
INSTANCE WORKDIR [EXTRA…]`, which execs the SITL binary with its parameters wiped and
ArduPilot's copter.parm as defaults. MAVLink goes out of SERIAL0 to UDP 14550 + 10·INSTANCE
(ArduCopter is the UDP client), the JSON physics interface to UDP 9002 + 10·INSTANCE.
Parameters that must hold from boot (a simulated motor failure, a battery limit) go in a
second --defaults file written into WORKDIR; the rest are set over MAVLink by the flight
client (PARAM_SET, checked by the PARAM_VALUE that answers it).
"""

from __future__ import annotations

import os
import signal
import subprocess
from dataclasses import dataclass
from pathlib import Path

from companion.autopilot.process import stop_group

ENV_DIR = "ARDUPILOT_SITL_DIR"
MODELS = ("+", "x", "JSON")


class ArduPilotNotFound(Exception):
    """No ArduCopter SITL build where we looked; the message says where."""


def mavlink_port(instance: int) -> int:
    """The UDP port ArduCopter's SERIAL0 sends MAVLink to (the companion listens there)."""
    return 14550 + 10 * instance


def json_port(instance: int) -> int:
    """The UDP port ArduCopter's JSON physics backend sends its servo packets to."""
    return 9002 + 10 * instance


def locate(explicit: str | None) -> Path:
    """DIR, else $ARDUPILOT_SITL_DIR, else ../shared/sitl/ardupilot beside the repository or
    the working directory."""
    here = Path(__file__).resolve().parents[2]
    cands: list[Path] = []
    if explicit:
        cands.append(Path(explicit))
    elif os.environ.get(ENV_DIR):
        cands.append(Path(os.environ[ENV_DIR]))
    else:
        cands += [here.parent / "shared" / "sitl" / "ardupilot", Path.cwd().parent / "shared" / "sitl" / "ardupilot"]
    for c in cands:
        if (c / "run-arducopter").is_file() and (c / "arducopter").is_file():
            return c.resolve()
    how = "--ardupilot DIR" if explicit else f"--ardupilot DIR or ${ENV_DIR}"
    raise ArduPilotNotFound(f"no ArduCopter SITL build (run-arducopter and arducopter) in "
                            f"{', '.join(map(str, dict.fromkeys(cands)))}; give {how}")  # fmt: skip


def write_defaults(path: Path, params: dict[str, float]) -> Path:
    """A parameter file in ArduPilot's format (NAME VALUE per line)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("".join(f"{k} {v:.9g}\n" for k, v in params.items()))
    return path


@dataclass
class ArduCopterProcess:
    """A running ArduCopter SITL; `stop()` ends it (SIGTERM, then SIGKILL)."""

    proc: subprocess.Popen
    workdir: Path
    stdout_path: Path
    instance: int
    model: str

    def output(self) -> str:
        try:
            return self.stdout_path.read_text(errors="replace")
        except OSError:
            return ""

    def dataflash_log(self) -> Path | None:
        """The newest DataFlash log (WORKDIR/logs/NNNNNNNN.BIN; ArduCopter opens one at arming)."""
        logs = sorted((self.workdir / "logs").glob("*.BIN"), key=lambda p: p.stat().st_mtime)
        return logs[-1].resolve() if logs else None

    def stop(self, timeout_s: float = 10.0) -> int | None:
        stop_group(self.proc, (signal.SIGTERM, signal.SIGKILL), timeout_s)
        return self.proc.returncode


def start(src: Path, model: str, instance: int, workdir: Path, params: dict[str, float] | None = None,
          speedup: float | None = None, extra: tuple[str, ...] = ()) -> ArduCopterProcess:  # fmt: skip
    """Start `run-arducopter MODEL INSTANCE WORKDIR` with PARAMS as defaults from boot (on top of
    the build's copter.parm), ArduPilot's --speedup for its own physics, and EXTRA options."""
    if model not in MODELS:
        raise ValueError(f"unknown ArduCopter model {model!r} ({', '.join(MODELS)})")
    workdir = workdir.resolve()
    workdir.mkdir(parents=True, exist_ok=True)
    args = [str(src / "run-arducopter"), model, str(instance), str(workdir)]
    if params:
        mine = write_defaults(workdir / "companion.parm", params)
        args += ["--defaults", f"{src / 'copter.parm'},{mine}"]  # the later file wins
    if speedup is not None:
        args += ["--speedup", f"{speedup:g}"]
    args += list(extra)
    out = workdir / "arducopter.out"
    fh = out.open("w")
    proc = subprocess.Popen(args, cwd=workdir, stdin=subprocess.DEVNULL, stdout=fh, stderr=subprocess.STDOUT,
                            start_new_session=True)  # fmt: skip
    fh.close()
    return ArduCopterProcess(proc, workdir, out, instance, model)
