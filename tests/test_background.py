"""The study's background process (kneepin.study.background): results in order, errors
raised in the main process, a dead worker reported, Ctrl-C leaving no process or file."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from kneepin.exceptions import DataFileError
from kneepin.io.output import LOCK_NAME
from kneepin.study.background import Background, BackgroundError

ROOT = Path(__file__).resolve().parents[1]


def worker_pid() -> int:
    return os.getpid()


def raise_data_error(name: str) -> None:
    raise DataFileError(f"{name}: column 'x' is missing")


def die() -> None:
    os._exit(7)


@pytest.mark.parametrize("parallel", [True, False])
def test_results_come_back_in_order_from_the_other_process(parallel):
    with Background(parallel) as background:
        pending = [background.submit(np.linalg.norm, np.array([3.0, 4.0 * k])) for k in range(5)]
        pid = background.submit(worker_pid)
        assert [p.result() for p in reversed(pending)] == [np.hypot(3.0, 4.0 * k)
                                                           for k in reversed(range(5))]
        assert (pid.result() != os.getpid()) == parallel


def test_a_job_error_is_raised_in_the_main_process_with_its_message():
    with Background() as background:
        failed = background.submit(raise_data_error, "trial.csv")
        after = background.submit(worker_pid)
        with pytest.raises(DataFileError, match="trial.csv: column 'x' is missing"):
            failed.result()
        assert after.result() != os.getpid()  # the worker goes on


def test_a_dead_worker_is_reported_not_waited_for():
    with Background() as background:
        pending = background.submit(die)
        with pytest.raises(BackgroundError, match="ended unexpectedly .exit code 7"):
            pending.result()


def test_an_error_in_the_main_process_kills_the_worker():
    with pytest.raises(KeyboardInterrupt), Background() as background:
        background.submit(time.sleep, 60)
        process = background._process
        raise KeyboardInterrupt
    assert not process.is_alive()


def _children(pid: int) -> list[int]:
    path = Path(f"/proc/{pid}/task/{pid}/children")
    return [int(c) for c in path.read_text().split()] if path.exists() else []


@pytest.mark.skipif(not Path("/proc/self/task").exists(), reason="needs Linux /proc")
def test_ctrl_c_during_a_study_stops_both_processes_and_leaves_no_half_file(tmp_path):
    """Ctrl-C reaches the whole process group: the worker ignores it, the main process
    stops it, removes nothing complete, leaves no temporary and frees the folder."""
    out = tmp_path / "o"
    script = textwrap.dedent(f"""
        import sys
        from kneepin.cli import main
        sys.exit(main(["study", "--out", {str(out)!r}, "--criteria", "J1,J3",
                       "--quiet"]))
        """)
    run = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE,
                           stderr=subprocess.PIPE, text=True, start_new_session=True,
                           env={**os.environ, "PYTHONPATH": str(ROOT)})
    deadline = time.monotonic() + 30
    while not _children(run.pid) and time.monotonic() < deadline:
        time.sleep(0.05)
    workers = _children(run.pid)
    assert workers, "the background process never started"
    time.sleep(0.5)  # solving, the worker rendering or importing
    os.killpg(run.pid, signal.SIGINT)
    _, err = run.communicate(timeout=30)
    assert run.returncode == 130, err
    assert err.startswith("kneepin: interrupted; "), err
    assert "no half-written file was left" in err or "nothing was written" in err
    for pid in workers:
        assert not Path(f"/proc/{pid}").exists() or "Z" in Path(
            f"/proc/{pid}/stat").read_text().split()[2]
    if out.exists():
        assert not [p for p in out.iterdir() if p.name.endswith(".tmp")]
        assert not (out / LOCK_NAME).exists()


def test_a_figure_failing_in_the_background_is_an_internal_error_and_leaves_no_file(
        tmp_path, capsys, monkeypatch):
    """A bug in a figure (raised in the background process) ends the study like one in the
    main process: exit code 3, its message, complete files only, the folder freed."""
    from kneepin.cli import main
    from kneepin.study import figures

    def broken(*args, **kwargs):
        raise RuntimeError("a plotting bug")

    monkeypatch.setattr(figures, "trial_moments", broken)  # the forked worker inherits it
    out = tmp_path / "o"
    assert main(["study", "--out", str(out), "--criteria", "J1", "--planes", "3d",
                 "--quiet"]) == 3
    err = capsys.readouterr().err
    assert err.startswith("kneepin: internal error: RuntimeError: a plotting bug"), err
    assert "no half-written file was left" in err
    assert not [p for p in out.iterdir() if p.name.endswith(".tmp")]
    assert not (out / LOCK_NAME).exists() and not (out / "report.md").exists()
