"""stop_on_signals: the uninterrupted path lists this process's children without psutil;
after a signal the children started inside are ended and the ones from before are not."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import psutil
import pytest

from gnss_outliers.pipelines import interrupts

pytestmark = pytest.mark.skipif(sys.platform == "win32", reason="needs POSIX signals")

SLEEPER = [sys.executable, "-c", "import time; time.sleep(60)"]
#: a child that starts a grandchild and waits for it
NESTED = [sys.executable, "-c",
          "import subprocess, sys, time; subprocess.Popen([sys.executable, '-c', "
          "'import time; time.sleep(60)']); time.sleep(60)"]


def _alive(p: subprocess.Popen) -> bool:
    return p.poll() is None


def test_the_uninterrupted_path_imports_no_psutil():
    code = ("import json, sys\n"
            "from gnss_outliers.pipelines import interrupts\n"
            "with interrupts.stop_on_signals():\n"
            "    pass\n"
            "print(json.dumps(sorted(m for m in sys.modules if m.split('.')[0] in "
            "('psutil', 'multiprocessing'))))\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       check=True, timeout=120)
    assert json.loads(r.stdout.strip().splitlines()[-1]) == []


def test_descendants_are_those_psutil_lists():
    procs = [subprocess.Popen(NESTED), subprocess.Popen(SLEEPER)]
    try:
        deadline = time.monotonic() + 20
        want = set()
        while time.monotonic() < deadline:
            want = {p.pid for p in psutil.Process().children(recursive=True)}
            if len(want) >= 3:
                break
            time.sleep(0.05)
        assert len(want) >= 3, want
        assert interrupts._descendant_pids() == want
    finally:
        for p in procs:
            for q in psutil.Process(p.pid).children(recursive=True):
                q.kill()
            p.kill()
            p.wait()


def test_a_signal_ends_the_children_started_inside_only():
    before = subprocess.Popen(SLEEPER)
    inside = None
    try:
        with pytest.raises(interrupts.Interrupted):
            try:
                with interrupts.stop_on_signals():
                    inside = subprocess.Popen(SLEEPER)
                    os.kill(os.getpid(), signal.SIGTERM)
                    time.sleep(5)       # the signal interrupts this
            finally:
                interrupts.restore_handlers()
        assert not _alive(inside) and _alive(before)
    finally:
        for p in (before, inside):
            if p is not None and _alive(p):
                p.kill()
                p.wait()
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL
