"""`make test-matrix`: the default test suite and a short demo on every Blender the manifest claims.

Per version, a virtual environment .venvs/bpy-<version>/ (kept while its requirements stay the
same) with that release's bpy module on its Python, the numpy its bpy asks for, and the rest of
requirements.txt; in it ``pytest`` (the default suite) and ``python -m validation.demo --quick``
(its recall and precision at 1 px: of the mirror pixels where Cycles shows an object, and of
those where the morph shows one, the shares within 1 px of Cycles). A summary table at the end;
the exit status is 1 if any version failed. Logs and results: out/matrix/bpy-<version>/.

Standard library only: it runs on any Python 3 (make uses python3).
"""

from __future__ import annotations

import argparse
import glob
import json
import os
import shutil
import subprocess
import sys
import time
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
VENVS = ROOT / ".venvs"
RESULTS = ROOT / "out" / "matrix"

# (Python, pins replacing requirements.txt's): the newest release of each supported series.
MATRIX = (
    ("3.11", {"bpy": "4.2.23", "numpy": "2.4.6"}),  # 4.2 LTS; its bpy names no numpy: what pip picks for it
    ("3.11", {"bpy": "4.5.17", "numpy": "1.26.4"}),  # 4.5 LTS; bpy asks numpy>=1.26,<2.0
    ("3.11", {"bpy": "5.0.1", "numpy": "1.26.4"}),  # bpy pins numpy 1.26.4
    ("3.13", {}),  # the newest release, the development version: requirements.txt as it is
)
# The demo's floor for recall and for precision, as tests/test_against_cycles.py asks of the same scene.
LEAST_SHARE = 0.95
MEASURES = ("recall", "precision")  # demo.json's figures, addon/core/compare.py's
# Limits in seconds, about 4x the slowest measured here (install 35 s, suite 300 s, demo 60 s):
# a hung interpreter exit must fail the run inside CI's time, not stall it.
INSTALL_TIMEOUT, TESTS_TIMEOUT, DEMO_TIMEOUT = 600, 1200, 300


@dataclass
class Result:
    name: str
    python: str = "?"
    numpy: str = "?"
    passed: int = 0
    failed: int = 0  # failures and errors
    skipped: int = 0
    demo: dict | None = None  # measure -> reflection morphing's figure, from demo.json
    seconds: float = 0.0
    problem: str = ""  # why the version failed, empty when it passed


def interpreter(minor: str) -> str:
    """The newest pyenv Python ``minor`` (e.g. 3.11), else python<minor> on PATH."""
    roots = []
    if shutil.which("pyenv"):
        roots.append(subprocess.run(["pyenv", "root"], capture_output=True, text=True).stdout.strip())
    roots.append(os.path.expanduser("~/.pyenv"))
    for root in roots:
        found = glob.glob(f"{root}/versions/{minor}.*/bin/python{minor}")
        if found:
            return max(found, key=lambda p: [int(x) for x in Path(p).parts[-3].split(".") if x.isdigit()])
    on_path = shutil.which(f"python{minor}")
    if on_path is None:
        raise FileNotFoundError(f"Python {minor} not found (pyenv install {minor})")
    return on_path


def requirements(pins: dict) -> list[str]:
    """requirements.txt's lines with ``pins`` (name -> version) in place of its own."""
    lines = []
    for line in (ROOT / "requirements.txt").read_text().splitlines():
        line = line.split("#")[0].strip()
        if line:
            name = line.split("==")[0].strip().lower()
            lines.append(f"{name}=={pins[name]}" if name in pins else line)
    return lines


def venv(python: str, reqs: list[str], log) -> Path:
    """The version's environment: made anew unless its stamp says it holds exactly ``reqs``
    installed by ``python``."""
    name = next(r for r in reqs if r.startswith("bpy==")).replace("==", "-")
    folder = VENVS / name
    stamp = folder / ".requirements"
    wanted = "\n".join([f"# {python}", *reqs]) + "\n"
    if stamp.exists() and stamp.read_text() == wanted:
        return folder
    shutil.rmtree(folder, ignore_errors=True)
    subprocess.run([python, "-m", "venv", str(folder)], check=True, stdout=log, stderr=subprocess.STDOUT)
    req_file = folder / "requirements.txt"
    req_file.write_text("\n".join(reqs) + "\n")
    subprocess.run([str(folder / "bin" / "python"), "-m", "pip", "install", "--quiet", "--disable-pip-version-check",
                    "-r", str(req_file)], check=True, stdout=log, stderr=subprocess.STDOUT, timeout=INSTALL_TIMEOUT)
    stamp.write_text(wanted)  # last: an interrupted install is redone
    return folder


def run_version(python_minor: str, pins: dict) -> Result:
    reqs = requirements(pins)
    result = Result(next(r for r in reqs if r.startswith("bpy==")).replace("==", "-"))
    out = RESULTS / result.name
    shutil.rmtree(out, ignore_errors=True)
    out.mkdir(parents=True)
    start = time.perf_counter()
    step = "setup"
    try:
        with open(out / "setup.log", "w") as log:
            py = str(venv(interpreter(python_minor), reqs, log) / "bin" / "python")
        result.python, result.numpy = subprocess.run(
            [py, "-c", "import importlib.metadata as m, platform; print(platform.python_version(), m.version('numpy'))"],
            capture_output=True, text=True, check=True).stdout.split()
        step = "tests"
        junit = out / "junit.xml"
        status = _logged([py, "-m", "pytest", "-q", f"--junitxml={junit}"], out / "tests.log", TESTS_TIMEOUT)
        if junit.exists():
            suite = ET.parse(junit).getroot()
            suite = suite if suite.tag == "testsuite" else suite.find("testsuite")
            count = {k: int(suite.get(k, 0)) for k in ("tests", "failures", "errors", "skipped")}
            result.failed = count["failures"] + count["errors"]
            result.skipped = count["skipped"]
            result.passed = count["tests"] - result.failed - result.skipped
        problems = {}
        if status != 0 or not junit.exists():
            problems["tests"] = f"pytest exited {status}"
        status = _logged([py, "-m", "validation.demo", "--quick", "--out", str(out / "demo")], out / "demo.log",
                         DEMO_TIMEOUT)
        summary = out / "demo" / "demo.json"
        if status != 0 or not summary.exists():
            problems["demo"] = f"demo exited {status}"
        else:
            figures = json.loads(summary.read_text())
            result.demo = {m: figures[m]["reflection morphing"] for m in MEASURES}
            low = [m for m in MEASURES if not result.demo[m] >= LEAST_SHARE]  # NaN precision is low too
            if low:
                problems["demo"] = f"demo: {_figures(result)} (least {100 * LEAST_SHARE:.0f}%)"
        if problems:
            step = next(iter(problems))
            result.problem = "; ".join(problems.values())
    except (subprocess.SubprocessError, OSError) as e:
        result.problem = f"{step}: {e}"
    result.seconds = time.perf_counter() - start
    print(f"{result.name}: {result.passed} passed, {result.failed} failed, demo {_figures(result)}, "
          f"{result.seconds:.0f} s{': FAILED, ' + result.problem if result.problem else ''}", flush=True)
    log = out / f"{step}.log"
    if result.problem and log.exists():
        print(f"--- the last lines of {log.relative_to(ROOT)}:", *log.read_text(errors="replace").splitlines()[-30:],
              sep="\n", flush=True)
    return result


def _figures(result: Result) -> str:
    """The demo's recall and precision, or "-" where the demo gave none."""
    if result.demo is None:
        return "-"
    return " / ".join(f"{m} {100 * result.demo[m]:.1f}%" for m in MEASURES)


def _logged(cmd, log_path: Path, timeout: float) -> int:
    """Run ``cmd`` in the repository root, its output into ``log_path``; its exit status, 124 on
    a timeout."""
    with open(log_path, "w") as log:
        try:
            return subprocess.run(cmd, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                  timeout=timeout).returncode
        except subprocess.TimeoutExpired:
            log.write(f"\n[test_matrix] timed out after {timeout:.0f} s\n")
            return 124


def table(results: list[Result]) -> str:
    rows = [("Blender (bpy)", "Python", "numpy", "tests passed", "failed", "skipped",
             *(f"demo {m}" for m in MEASURES), "seconds", "")]
    for r in results:
        figures = [f"{100 * r.demo[m]:.1f}%" if r.demo is not None else "-" for m in MEASURES]
        rows.append((r.name.removeprefix("bpy-"), r.python, r.numpy, str(r.passed), str(r.failed), str(r.skipped),
                     *figures, f"{r.seconds:.0f}", r.problem or "ok"))
    widths = [max(len(row[i]) for row in rows) for i in range(len(rows[0]))]
    return "\n".join("  ".join(c.ljust(w) for c, w in zip(row, widths)).rstrip() for row in rows)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", nargs="+", metavar="BPY", help="only these bpy versions (e.g. 4.2.23)")
    args = ap.parse_args(argv)
    known = {dict(r.split("==") for r in requirements(pins))["bpy"]: (py, pins) for py, pins in MATRIX}
    unknown = set(args.only or ()) - set(known)
    if unknown:
        ap.error(f"not in the matrix: {', '.join(sorted(unknown))} (it has {', '.join(known)})")
    chosen = [known[v] for v in args.only] if args.only else list(known.values())
    start = time.perf_counter()
    results = [run_version(py, pins) for py, pins in chosen]
    print("\nTest matrix (out/matrix/):")
    print(table(results))
    failed = [r.name for r in results if r.problem]
    print(f"\n{len(results) - len(failed)} of {len(results)} versions passed in {time.perf_counter() - start:.0f} s"
          + (f"; failed: {', '.join(failed)}" if failed else ""))
    print(f"matrix: {sum(r.passed for r in results)} passed, {sum(r.failed for r in results)} failed")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
