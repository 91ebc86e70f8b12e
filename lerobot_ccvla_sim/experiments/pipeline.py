"""A resumable runner for experiment plans of CLI commands (generate, train, evaluate).

A plan is a list of :class:`Step`: a command and the directory it fills. The runner

* runs the steps one after another (two trainings or evaluations on two cores slow each other ≈ 7×), or with
  ``jobs > 1`` up to that many at once, each as soon as the steps it reads from are done (:func:`depends_on`:
  a step depends on every earlier step whose directory appears in its command). Only for plans of tiny steps
  whose time is process start-up (``reproduce --quick``): full-size trainings must stay serial;
* marks a finished step with ``<out_dir>/.ccvla_step_done.json`` (wall and CPU time, command), skips it next
  time if its command is the same (a changed command, e.g. other evaluation seeds, makes it *stale*: it runs
  again);
* restarts an unfinished step cleanly: its directory is removed before it runs again, so an interrupted
  ``lerobot-train`` or ``lerobot-eval`` never leaves half a result behind that a later step could read;
* writes each step's stdout and stderr to ``<log_dir>/<name>.log`` and shows a progress bar over the steps;
* prints the planned and the actual wall time of each step and of the plan.
"""

from __future__ import annotations

import json
import os
import resource
import shlex
import shutil
import subprocess
import sys
import time
from concurrent.futures import FIRST_COMPLETED, Future, ThreadPoolExecutor, wait
from dataclasses import dataclass, field
from pathlib import Path

from tqdm import tqdm

DONE_MARKER = ".ccvla_step_done.json"


def console_script(name: str) -> str:
    """The path of console script ``name`` in this interpreter's environment (``name`` itself, for a PATH
    lookup, when the environment has none)."""
    path = Path(sys.executable).with_name(name)
    return str(path) if path.exists() else name


class StepFailed(RuntimeError):
    """A step's command exited with a non-zero status."""


@dataclass
class Step:
    """One command of a plan."""

    name: str  # unique, also the log file's name ("/" allowed: sub-folders)
    cmd: list[str]  # argv; run with the plan's environment
    out_dir: Path  # the directory the command fills (removed before a re-run)
    estimate_s: float  # planned wall time on the reference machine (2 cores)
    env: dict[str, str] = field(default_factory=dict)  # extra environment variables

    @property
    def marker(self) -> Path:
        return Path(self.out_dir) / DONE_MARKER

    def is_done(self) -> bool:
        """Finished, by this very command: a marker left by another command (the same cell evaluated on other
        seeds, a training with other flags) makes the step stale, and it runs again from a clean directory
        rather than passing its old result off as this one. The executable's path is not compared."""
        return self.marker.exists() and not self.stale()

    def stale(self) -> bool:
        """A done marker exists but records another command than this step's."""
        if not self.marker.exists():
            return False
        try:
            recorded = json.loads(self.marker.read_text()).get("cmd")
        except (OSError, ValueError):
            return True
        return not isinstance(recorded, list) or [str(a) for a in recorded[1:]] != [
            str(a) for a in self.cmd[1:]
        ]


def children_cpu_s() -> float:
    """CPU seconds (user + system) of this process's finished child processes."""
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return ru.ru_utime + ru.ru_stime


def spent(steps: list[Step]) -> dict[str, float]:
    """Wall and CPU seconds the finished steps took when they ran (from their done markers, so over every
    call that ran part of the plan); ``cpu_s`` counts only the markers that recorded it."""
    wall = cpu = 0.0
    for s in steps:
        if s.is_done():
            done = json.loads(s.marker.read_text())
            wall += float(done.get("wall_s", 0.0))
            cpu += float(done.get("cpu_s", 0.0))
    return {"steps_wall_s": wall, "steps_cpu_s": cpu}


def _fmt_s(s: float) -> str:
    return f"{s / 60:.1f} min" if s >= 60 else f"{s:.0f} s"


def describe(steps: list[Step]) -> str:
    """The plan as a table: step, done/todo, planned time; total of what is left."""
    names = {s.name for s in steps}
    if len(names) != len(steps):
        raise ValueError("step names must be unique")
    rows = [f"{'step':<44} {'status':<6} {'planned':>10}"]
    left = 0.0
    for s in steps:
        done = s.is_done()
        left += 0.0 if done else s.estimate_s
        status = "done" if done else "stale" if s.stale() else "todo"
        rows.append(f"{s.name:<44} {status:<6} {_fmt_s(s.estimate_s):>10}")
    rows.append(f"{'left to run':<51} {_fmt_s(left):>10}")
    return "\n".join(rows)


def depends_on(step: Step, earlier: list[Step]) -> list[Step]:
    """The steps of ``earlier`` whose output directory ``step``'s command names (as an argument or inside one,
    e.g. ``--dataset.root=<dir>`` or ``--policy.path=<dir>/checkpoints/last/pretrained_model``)."""
    args = [str(a) for a in step.cmd]

    def names(d: Path) -> bool:
        d = str(d).rstrip("/")
        return any(d == a or f"{d}/" in a or a.endswith(f"={d}") for a in args)

    return [e for e in earlier if names(Path(e.out_dir))]


def _run_one(s: Step, log_dir: Path) -> tuple[int, float, float, Path]:
    """Run step ``s`` from a clean directory; returns (exit status, wall s, CPU s of the process, log)."""
    log = Path(log_dir) / f"{s.name}.log"
    log.parent.mkdir(parents=True, exist_ok=True)
    if Path(s.out_dir).exists():
        shutil.rmtree(s.out_dir)  # an interrupted run: start it again from nothing
    Path(s.out_dir).parent.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    with open(log, "w", encoding="utf-8") as f:
        f.write("$ " + shlex.join(s.cmd) + "\n")
        f.flush()
        proc = subprocess.Popen(s.cmd, stdout=f, stderr=subprocess.STDOUT, env={**os.environ, **s.env})
        _, status, usage = os.wait4(proc.pid, 0)  # this child's own rusage, also when steps run in parallel
        proc.returncode = os.waitstatus_to_exitcode(status)
    return proc.returncode, time.perf_counter() - t0, usage.ru_utime + usage.ru_stime, log


def run_steps(steps: list[Step], log_dir: Path, progress: bool = True, jobs: int = 1) -> dict[str, float]:
    """Run every step that is not done, ``jobs`` at a time (see the module docstring); return ``{name: wall
    seconds}`` of the steps run now.

    Raises :class:`StepFailed` (naming the log) at the first failing step, after the steps already running
    have finished; the steps done before stay done.
    """
    if jobs < 1:
        raise ValueError(f"jobs must be >= 1, got {jobs}")
    print(describe(steps), flush=True)
    todo = [s for s in steps if not s.is_done()]
    deps = {s.name: [d.name for d in depends_on(s, steps[: steps.index(s)]) if not d.is_done()] for s in todo}
    walls: dict[str, float] = {}
    failed: StepFailed | None = None
    running: dict[Future, Step] = {}
    bar = tqdm(total=len(todo), desc="experiment", unit="step", disable=not progress)
    pending = list(todo)
    try:
        with ThreadPoolExecutor(max_workers=jobs) as pool:
            while pending or running:
                if failed is None:
                    for s in [s for s in pending if all(d in walls for d in deps[s.name])][
                        : jobs - len(running)
                    ]:
                        pending.remove(s)
                        running[pool.submit(_run_one, s, log_dir)] = s
                        bar.set_postfix_str(", ".join(r.name for r in running.values()))
                if not running:
                    break  # a failure left the rest unrunnable
                finished, _ = wait(running, return_when=FIRST_COMPLETED)
                for fut in finished:
                    s = running.pop(fut)
                    rc, wall, cpu, log = fut.result()
                    if rc != 0:
                        tail = log.read_text(encoding="utf-8", errors="replace")[-2000:]
                        failed = failed or StepFailed(f"step {s.name} failed (rc {rc}); log {log}:\n{tail}")
                        continue
                    Path(s.out_dir).mkdir(parents=True, exist_ok=True)
                    s.marker.write_text(json.dumps({"wall_s": wall, "cpu_s": cpu, "cmd": s.cmd}, indent=1))
                    walls[s.name] = wall
                    bar.update(1)
                    tqdm.write(f"{s.name}: {_fmt_s(wall)} (planned {_fmt_s(s.estimate_s)})")
    finally:
        bar.close()
    if failed is not None:
        raise failed
    planned = sum(s.estimate_s for s in todo if s.name in walls)
    print(f"ran {len(walls)} steps: {_fmt_s(sum(walls.values()))} (planned {_fmt_s(planned)})", flush=True)
    return walls
