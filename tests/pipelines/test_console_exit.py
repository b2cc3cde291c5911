"""The console script's exit (``cli.run``): the process ends without the interpreter's
teardown of its modules, but after everything a caller can observe — the command's output,
its exit code, the exit handlers a command registers and the threads it leaves running."""

from __future__ import annotations

import subprocess
import sys

# a command wrapped to register an exit handler and start a slow non-daemon thread, as an
# MLflow run or an executor would; both must have run when the process has ended
WRAPPED = """
import atexit, pathlib, sys, threading, time
from gnss_outliers.pipelines import cli
marker = pathlib.Path(sys.argv[1])
original = cli.COMMANDS["datasets"]

def command(args):
    atexit.register(lambda: marker.with_suffix(".atexit").write_text("ran"))
    threading.Thread(target=lambda: (time.sleep(0.3),
                                     marker.with_suffix(".thread").write_text("done"))).start()
    return original(args)

cli.COMMANDS["datasets"] = command
sys.argv = ["gnss-outliers", *sys.argv[2:]]
cli.run()
"""


def run_wrapped(tmp_path, *argv):
    return subprocess.run([sys.executable, "-c", WRAPPED, str(tmp_path / "m"), *argv],
                          capture_output=True, text=True, timeout=120)


def test_output_handlers_and_threads_complete_before_the_exit(tmp_path):
    r = run_wrapped(tmp_path, "datasets")
    assert r.returncode == 0, r.stderr
    rows = r.stdout.strip().splitlines()
    assert rows[0].startswith("name") and any(x.startswith("urbannav_hk_tst ") for x in rows)
    assert (tmp_path / "m.atexit").read_text() == "ran"
    assert (tmp_path / "m.thread").read_text() == "done"


def test_the_exit_code_of_a_refused_input_is_kept(tmp_path):
    r = run_wrapped(tmp_path, "ingest", "--dataset", "no_such_dataset")
    assert r.returncode == 2
    assert "unknown dataset 'no_such_dataset'" in r.stderr and "Traceback" not in r.stderr


def test_an_unexpected_exception_takes_the_normal_exit(tmp_path):
    code = ("import sys\nfrom gnss_outliers.pipelines import cli\n"
            "def boom(args):\n    raise RuntimeError('a bug')\n"
            "cli.COMMANDS['datasets'] = boom\nsys.argv = ['gnss-outliers', 'datasets']\n"
            "cli.run()\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 1
    assert "Traceback" in r.stderr and "RuntimeError: a bug" in r.stderr


def test_output_larger_than_a_pipe_is_written_whole(tmp_path):
    """stdout is flushed before the process ends: a summary longer than the pipe's buffer
    arrives complete."""
    code = ("import sys\nfrom gnss_outliers.pipelines import cli\n"
            "cli.COMMANDS['datasets'] = lambda args: 'x' * 300000 + 'END'\n"
            "sys.argv = ['gnss-outliers', 'datasets']\ncli.run()\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0 and r.stdout.rstrip().endswith("END")
    assert len(r.stdout.strip()) == 300003
