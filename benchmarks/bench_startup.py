"""Whole-process cost of a command, beside RTKLIB's ``rnx2rtkp`` on the same files.

Runs, alternating (A B A B ...), ``gnss-outliers --help``, ``gnss-outliers ingest --dataset
urbannav_hk_tst --force`` (read RINEX obs + nav, preprocess, WLS, write the tables) and
``rnx2rtkp -p 0 -sys G,C`` on the same three files, and prints the median wall time of each
and the ratio ingest / rnx2rtkp (wall and CPU seconds). Beside them the floor the libraries
set: a bare interpreter, one importing what the RINEX ingest needs (numpy, pyarrow.parquet;
it runs without pandas: ``features/columns.py``), the same with the config's yaml (its
records are ``pipelines/settings_base.py``, no pydantic), and pandas alone, each ending as
the command line does (``cli.run``: the process ends without the interpreter's teardown of
its modules), and numpy + pyarrow once more with the teardown. Also the import time of the
ingest command (``python -X importtime``).

Every command reads the dataset catalog; the one warm-up ingest before the timed runs also
fills the parsed-YAML cache (``pipelines/yaml_documents.py``), as any earlier command of the
user would, so the timed ingests import no PyYAML (a first command ever parses it, ~20 ms).

Run it with the interpreter of a wheel install to time what a user gets (no editable-install
finder on the import path): ``/path/to/venv/bin/python benchmarks/bench_startup.py``.

The package's modules are byte-compiled first, as installing the wheel does (pip compiles
every module): in a checkout run with ``PYTHONDONTWRITEBYTECODE`` set, every command would
otherwise compile the project's sources again. ``--no-compile`` measures that case.

Usage: python benchmarks/bench_startup.py [--repeats 7] [--no-compile]   (needs
$GNSS_OUTLIERS_DATA and, for the peer, ``rnx2rtkp`` on the PATH: ``apt-get install rtklib``)
"""

from __future__ import annotations

import argparse
import compileall
import os
import resource
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def timed(cmd: list[str], **kw) -> tuple[float, float]:
    """(wall s, CPU s of the child: user + system) of one run of ``cmd``."""
    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, **kw)
    wall = time.perf_counter() - t0
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    return wall, (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)


#: the package's top folders (pyproject's package-dir maps them into ``gnss_outliers``)
PACKAGE_ROOTS = ("gnss_outliers", "gnss_outliers.features", "gnss_outliers.estimation",
                 "gnss_outliers.models", "gnss_outliers.pipelines")


def compile_package() -> int:
    """Byte-compile every module of the installed package, as ``pip install`` does; the
    number of modules compiled or already current."""
    r = subprocess.run([sys.executable, "-c",
                        "import importlib\n"
                        f"for n in {PACKAGE_ROOTS!r}:\n"
                        "    print(importlib.import_module(n).__path__[0])"],
                       capture_output=True, text=True, check=True)
    dirs = [Path(d) for d in r.stdout.splitlines() if d]
    for d in dirs:
        compileall.compile_dir(d, quiet=1)
    return len({p for d in dirs for p in d.rglob("*.py")})


def import_ms(args: list[str]) -> float:
    """Total import time (ms) of one process running ``gnss-outliers ARGS``: the sum of the
    cumulative times of its top-level imports (``python -X importtime``)."""
    r = subprocess.run([sys.executable, "-X", "importtime", "-m", "gnss_outliers.pipelines.cli",
                        *args], capture_output=True, text=True, check=True)
    top = re.finditer(r"^import time:\s+\d+ \|\s+(\d+) \| (\S.*)$", r.stderr, re.MULTILINE)
    return sum(int(m.group(1)) for m in top) / 1e3


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--no-compile", action="store_true",
                    help="leave the package's modules without bytecode")
    a = ap.parse_args()
    if not a.no_compile:
        print(f"byte-compiled the package's {compile_package()} modules")
    data = Path(os.environ["GNSS_OUTLIERS_DATA"]) / "urbannav_hk_tst_20190428"
    exe = Path(sys.executable).with_name("gnss-outliers")
    rnx = shutil.which("rnx2rtkp")
    ws = Path(tempfile.mkdtemp(prefix="bench_startup_"))
    ingest = [str(exe), "ingest", "--dataset", "urbannav_hk_tst", "--workspace", str(ws),
              "--force"]
    helpcmd = [str(exe), "--help"]
    peer = None
    if rnx:
        peer = [rnx, "-p", "0", "-sys", "G,C", "-o", str(ws / "out.pos"),
                str(data / "COM3_190428_124409.obs"), str(data / "hksc1180.19n"),
                str(data / "hksc1180.19b")]
    # the floors end as the command line does (cli.run: no teardown of the modules, which
    # takes 60-90 ms once numpy and pyarrow are loaded); "teardown" keeps the normal exit
    quick = "; import os; os._exit(0)"
    bare = [sys.executable, "-c", "pass"]
    libs = [sys.executable, "-c", "import numpy, pyarrow.parquet" + quick]
    libs_teardown = [sys.executable, "-c", "import numpy, pyarrow.parquet"]
    config_libs = [sys.executable, "-c", "import numpy, pyarrow.parquet, yaml" + quick]
    pandas = [sys.executable, "-c", "import pandas" + quick]
    timed(ingest)  # warm the file cache and the workspace once
    cmds = {"help": helpcmd, "ingest": ingest, "bare": bare, "libs": libs,
            "libs_teardown": libs_teardown, "config_libs": config_libs, "pandas": pandas}
    if peer:
        cmds["rnx2rtkp"] = peer
    res = {k: [] for k in cmds}
    for _ in range(a.repeats):
        for k, cmd in cmds.items():
            res[k].append(timed(cmd))
    med = {k: (statistics.median(w for w, _ in v), statistics.median(c for _, c in v))
           for k, v in res.items()}
    print(f"whole process, median of {a.repeats} alternating runs (wall s / CPU s):")
    rows = [("gnss-outliers --help", "help"), ("gnss-outliers ingest (TST)", "ingest"),
            ("rnx2rtkp -p 0 (same files)", "rnx2rtkp"), ("python -c pass", "bare"),
            ("python: numpy, pyarrow.parquet", "libs"),
            ("  the same with teardown", "libs_teardown"),
            ("  + yaml", "config_libs"), ("python: pandas alone", "pandas")]
    for label, k in rows:
        if k in med:
            print(f"  {label:32s} {med[k][0]:.3f} / {med[k][1]:.3f}")
    if peer:
        print(f"  ratio ingest / rnx2rtkp          {med['ingest'][0] / med['rnx2rtkp'][0]:.2f}"
              f" / {med['ingest'][1] / med['rnx2rtkp'][1]:.2f}")
    else:
        print("  rnx2rtkp not on the PATH (apt-get install rtklib): no peer figure")
    print(f"  imports of the ingest command {import_ms(ingest[1:]):.0f} ms "
          "(cumulative, -X importtime)")
    shutil.rmtree(ws, ignore_errors=True)


if __name__ == "__main__":
    main()
