"""The release wheel works where no Rust toolchain is: it is installed into a fresh virtual
environment whose PATH has no cargo or rustc, and there it imports quickly, runs the demo's
stream-only job and ``megaevent convert``, and passes the core-only tests, imported from the
wheel and not from the source tree; where qemu-user is installed, it also gives this CPU's bytes
on emulated CPUs without AVX-512 or without AVX.

Building the wheel takes minutes, so these tests use one built before: ``$MEGAEVENT_WHEEL``, or
the newest manylinux x86_64 wheel in ``dist/`` (``scripts/build-wheels`` writes it; ``.ci/run``
runs that script and installs that wheel). Without one they skip, saying so. The demo proper
(the README's main job, on a small route as in test_demo.py) needs the ``train`` extra, several GB
that a fresh environment would download on every run: it runs in a second virtual environment
that sees this interpreter's packages for torch and the rest, with the wheel's megaevent in front
(about 45 s on two cores)."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tarfile
import time
import zipfile
from pathlib import Path

import pytest
from tests.test_simd_levels import _SCRIPT as DIGESTS

REPO = Path(__file__).resolve().parents[1]
TESTS = Path(__file__).resolve().parent
# The tests that need only the core install (NumPy) plus the test runner's own packages.
CORE_TESTS = ["test_simd_levels.py", "test_frames.py", "test_i2e.py", "test_i2e_fused.py",
              "test_bad_input.py", "test_noise.py", "test_threads.py", "test_convert_imaging.py"]
RUNNER_PACKAGES = ["pytest>=8", "hypothesis>=6.100", "pillow>=10"]


def _wheel() -> Path:
    if os.environ.get("MEGAEVENT_WHEEL"):
        wheel = Path(os.environ["MEGAEVENT_WHEEL"])
        if not wheel.is_file():
            pytest.fail(f"MEGAEVENT_WHEEL={wheel} is not a file")
        return wheel
    built = sorted((REPO / "dist").glob("megaevent-*-abi3-manylinux*_x86_64*.whl"), key=lambda p: p.stat().st_mtime)
    if not built:
        pytest.skip("no built wheel: run scripts/build-wheels (writes dist/) or set MEGAEVENT_WHEEL")
    return built[-1]


def _no_rust_path(extra: Path) -> str:
    """PATH with the venv first and without any folder that holds cargo or rustc."""
    keep = [d for d in os.environ.get("PATH", "").split(os.pathsep)
            if d and not any(Path(d, tool).exists() for tool in ("cargo", "rustc", "rustup"))]
    path = os.pathsep.join([str(extra), *keep])
    assert shutil.which("cargo", path=path) is None and shutil.which("rustc", path=path) is None
    return path


def _env(venv: Path, home: Path) -> dict:
    env = {k: v for k, v in os.environ.items()
           if k not in ("PYTHONPATH", "VIRTUAL_ENV", "CARGO_HOME", "RUSTUP_HOME", "MEGAEVENT_SIMD")}
    env.update(PATH=_no_rust_path(venv / "bin"), VIRTUAL_ENV=str(venv), MEGAEVENT_SAMPLES=str(home / "samples"),
               XDG_CACHE_HOME=str(home / "cache"), PYTHONDONTWRITEBYTECODE="1")
    return env


def _run(cmd, env, cwd, timeout=600) -> subprocess.CompletedProcess:
    run = subprocess.run([str(c) for c in cmd], env=env, cwd=cwd, capture_output=True, text=True, timeout=timeout)
    assert run.returncode == 0, f"{cmd} exited {run.returncode}\n{run.stdout[-3000:]}\n{run.stderr[-3000:]}"
    return run


def _make_venv(where: Path, wheel: Path, packages, borrow: bool) -> Path:
    """A fresh venv holding the wheel; with ``borrow``, this interpreter's site-packages follow
    the venv's own on sys.path (a .pth file; --system-site-packages would miss them when this
    interpreter is itself a venv), so torch comes from there and megaevent from the wheel."""
    venv = where / "venv"
    _run([sys.executable, "-m", "venv", venv], os.environ, where)
    pip = [venv / "bin" / "python", "-m", "pip", "install", "--quiet", "--disable-pip-version-check"]
    _run([*pip, "--no-deps", wheel] if borrow else [*pip, wheel, *packages], os.environ, where)
    if borrow:
        own = _run([venv / "bin" / "python", "-c", "import sysconfig; print(sysconfig.get_path('purelib'))"], os.environ, where)
        outer = [p for p in sys.path if p.endswith(("site-packages", "dist-packages"))]
        Path(own.stdout.strip(), "zz-borrowed.pth").write_text("\n".join(outer) + "\n")
    return venv


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    wheel = _wheel()
    where = tmp_path_factory.mktemp("wheel")
    venv = _make_venv(where, wheel, RUNNER_PACKAGES, borrow=False)
    env = _env(venv, where)
    site = _run([venv / "bin" / "python", "-c", "import megaevent, megaevent._core as c; print(c.__file__)"], env, where).stdout
    assert Path(site.strip()).is_relative_to(venv), f"megaevent came from {site}, not the wheel"
    return wheel, venv, env, where


def test_wheel_is_a_small_abi3_manylinux_wheel():
    wheel = _wheel()
    assert "-cp310-abi3-" in wheel.name and "manylinux" in wheel.name
    assert wheel.stat().st_size < 10 * 2**20, f"{wheel.name} is {wheel.stat().st_size / 2**20:.1f} MiB"
    with zipfile.ZipFile(wheel) as z:
        names = z.namelist()
    assert "megaevent/_core.abi3.so" in names and "megaevent/cli.py" in names and "megaevent/py.typed" in names
    assert not any(n.startswith(("rust/", "tests/", "target/")) for n in names)


def test_sdist_holds_what_a_source_build_needs():
    sdists = sorted((REPO / "dist").glob("megaevent-*.tar.gz"), key=lambda p: p.stat().st_mtime)
    if not sdists:
        pytest.skip("no built sdist: run scripts/build-wheels (writes dist/)")
    with tarfile.open(sdists[-1]) as t:
        names = {n.split("/", 1)[1] for n in t.getnames() if "/" in n}
    for need in ("pyproject.toml", "Cargo.toml", "Cargo.lock", "rust/megaevent-core/src/sys/cpu.rs",
                 "rust/megaevent-py/src/lib.rs", "python/megaevent/__init__.py", "README.md"):
        assert need in names, f"the sdist lacks {need}"


def test_import_is_fast_and_needs_no_torch(installed):
    _, venv, env, where = installed
    # NumPy's own import is timed apart: it is most of the total and not this package's to cut.
    probe = ("import sys, time; t0 = time.perf_counter(); import numpy; t1 = time.perf_counter(); import megaevent; "
             "t2 = time.perf_counter(); print(t2 - t0, t2 - t1, 'torch' in sys.modules)")
    runs = [_run([venv / "bin" / "python", "-c", probe], env, where).stdout.split() for _ in range(3)]
    total, own = min(float(r[0]) for r in runs), min(float(r[1]) for r in runs)
    assert all(r[2] == "False" for r in runs), "import megaevent pulled in torch"
    print(f"import megaevent: {total * 1000:.0f} ms with NumPy, {own * 1000:.0f} ms after it")
    # The target is 100 ms in all; the bound on the package's own share leaves room for a loaded CI machine.
    assert own < 0.1, f"import megaevent took {own * 1000:.0f} ms after NumPy"


def test_stream_only_demo_and_convert_run_from_the_wheel(installed):
    _, venv, env, where = installed
    work = where / "jobs"
    work.mkdir()
    exe = venv / "bin" / "megaevent"
    demo = _run([exe, "demo", "--stream-only"], env, work)
    assert any((work / "megaevent-demo").rglob("*.png")), demo.stdout + demo.stderr
    _run([exe, "convert", "--no-progress"], env, work)
    assert len(list((work / "megaevent-out").rglob("*.png"))) > 0


def test_core_tests_pass_against_the_installed_wheel(installed):
    _, venv, env, where = installed
    # A copy outside the repository, so neither the source tree nor its python/ can be imported.
    copy = where / "tests"
    shutil.copytree(TESTS, copy, ignore=shutil.ignore_patterns("__pycache__", "test_wheel.py"))
    start = time.perf_counter()
    run = _run([venv / "bin" / "python", "-m", "pytest", "-q", "-p", "no:cacheprovider", "-x", *CORE_TESTS],
               {**env, "MEGAEVENT_SHARED": str(REPO.parent / "shared")}, copy, timeout=900)
    assert " passed" in run.stdout.splitlines()[-1], run.stdout[-2000:]
    print(f"core tests from the wheel: {time.perf_counter() - start:.0f} s: {run.stdout.splitlines()[-1]}")


@pytest.mark.parametrize("cpu, level", [("qemu64", "scalar"), ("Nehalem", "scalar"), ("Haswell", "avx2")])
def test_wheel_gives_the_same_bytes_on_cpus_without_avx512_or_avx(installed, cpu, level):
    # qemu's user mode runs the wheel on an emulated older CPU: no AVX at all (qemu64 is the plain
    # x86-64 baseline, Nehalem adds SSE4.2), or AVX2 without AVX-512. Any instruction outside its
    # run-time check would die with SIGILL there; every kernel must give this CPU's bytes.
    qemu = shutil.which("qemu-x86_64")
    if qemu is None:
        pytest.skip("qemu-x86_64 (Debian's qemu-user) is not installed: no older CPU to emulate")
    _, venv, env, where = installed
    python = venv / "bin" / "python"
    numpy = subprocess.run([qemu, "-cpu", cpu, python, "-c", "import numpy"], env=env, cwd=where, capture_output=True, timeout=300)
    if numpy.returncode != 0:
        pytest.skip(f"NumPy itself does not run on {cpu} (recent NumPy needs x86-64-v2), so the wheel cannot be tried there")
    env = {**env, "RAYON_NUM_THREADS": "2"}
    native = json.loads(_run([python, "-c", DIGESTS], env, where).stdout)
    emulated = json.loads(_run([qemu, "-cpu", cpu, python, "-c", DIGESTS], env, where, timeout=900).stdout)
    assert emulated["level"] == level
    assert set(emulated) == set(native)
    differ = sorted(k for k in native if k != "level" and emulated[k] != native[k])
    assert differ == [], f"{cpu} ({level}) differs from this CPU ({native['level']}) on {differ}"


def test_full_demo_runs_from_the_wheel(tmp_path):
    pytest.importorskip("torch")
    pytest.importorskip("faiss")
    pytest.importorskip("pytorch_metric_learning")
    venv = _make_venv(tmp_path, _wheel(), [], borrow=True)
    env = _env(venv, tmp_path)
    site = _run([venv / "bin" / "python", "-c", "import megaevent._core as c; print(c.__file__)"], env, tmp_path).stdout
    assert Path(site.strip()).is_relative_to(venv), f"megaevent came from {site}, not the wheel"
    run = _run([venv / "bin" / "megaevent", "demo", tmp_path / "demo", "--places", "20", "--train-places", "16",
                "--steps", "6", "--no-progress", "--device", "cpu"], env, tmp_path, timeout=1200)
    assert (tmp_path / "demo" / "results.md").is_file(), run.stdout[-2000:]


def test_no_build_setting_raises_the_cpu_floor_and_only_the_cpu_module_probes():
    # A target-cpu or target-feature flag would make the wheel die on CPUs without the feature;
    # a probe outside sys/cpu.rs would escape MEGAEVENT_SIMD, so the level tests would miss its path.
    configs = [REPO / ".cargo" / "config.toml", REPO / ".cargo" / "config", REPO / "Cargo.toml", REPO / "pyproject.toml",
               REPO / "rust" / "megaevent-core" / "Cargo.toml", REPO / "rust" / "megaevent-py" / "Cargo.toml",
               REPO / "scripts" / "build-wheels", REPO / ".ci" / "run"]
    for f in configs:
        if f.is_file():
            text = f.read_text()
            assert "target-cpu" not in text and "target-feature" not in text, f
    probes = [p.relative_to(REPO).as_posix() for p in (REPO / "rust").rglob("*.rs") if "is_x86_feature_detected" in p.read_text()]
    assert probes == ["rust/megaevent-core/src/sys/cpu.rs"]
