"""Whole-process cost of a command, beside RTKLIB's ``rnx2rtkp`` on the same files.

Runs, alternating (A B A B ...), ``gnss-outliers --help``, ``gnss-outliers ingest --dataset
urbannav_hk_tst --force`` (read RINEX obs + nav, preprocess, WLS, write the tables) and
``rnx2rtkp -p 0 -sys G,C`` on the same three files, and prints the median wall time of each
and the ratio ingest / rnx2rtkp. Also the import time of the ingest command alone
(``python -X importtime``).

Usage: python benchmarks/bench_startup.py [--repeats 7]   (needs $GNSS_OUTLIERS_DATA and, for
the peer, ``rnx2rtkp`` on the PATH: ``apt-get install rtklib``)
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def timed(cmd: list[str], **kw) -> float:
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, **kw)
    return time.perf_counter() - t0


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
    a = ap.parse_args()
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
    timed(ingest)  # warm the file cache and the workspace once
    res = {"help": [], "ingest": [], "rnx2rtkp": []}
    for _ in range(a.repeats):
        res["help"].append(timed(helpcmd))
        res["ingest"].append(timed(ingest))
        if peer:
            res["rnx2rtkp"].append(timed(peer))
    med = {k: statistics.median(v) for k, v in res.items() if v}
    print(f"whole process, median of {a.repeats} alternating runs (wall s):")
    print(f"  gnss-outliers --help          {med['help']:.3f}")
    print(f"  gnss-outliers ingest (TST)    {med['ingest']:.3f}")
    if peer:
        print(f"  rnx2rtkp -p 0 (same files)    {med['rnx2rtkp']:.3f}")
        print(f"  ratio ingest / rnx2rtkp       {med['ingest'] / med['rnx2rtkp']:.2f}")
    else:
        print("  rnx2rtkp not on the PATH (apt-get install rtklib): no peer figure")
    print(f"  imports of the ingest command {import_ms(ingest[1:]):.0f} ms "
          "(cumulative, -X importtime)")
    shutil.rmtree(ws, ignore_errors=True)


if __name__ == "__main__":
    main()
