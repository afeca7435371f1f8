"""``megaevent convert`` on a local Ray instance gives the local run's bytes and manifest."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from megaevent import _core
from megaevent.convert import Settings, convert
from megaevent.samples import scene

ray = pytest.importorskip("ray")


@pytest.fixture(scope="module")
def local_ray():
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, configure_logging=False)
    yield
    ray.shutdown()


def test_ray_conversion_equals_the_local_one(tmp_path: Path, local_ray: None) -> None:
    from megaevent.convert.ray import convert_ray

    src = tmp_path / "src"
    for i in range(10):
        (src / f"{i % 3}").mkdir(parents=True, exist_ok=True)
        (src / f"{i % 3}" / f"{i}.jpg").write_bytes(_core.encode_jpeg(scene(i, 48, 64), 90))
    (src / "0" / "broken.jpg").write_bytes(b"\xff\xd8\xff\xe0 truncated")
    settings = Settings(format="npz", size=(40, 30), variant="saccade", seed=5)
    remote = convert_ray(src, tmp_path / "ray", settings, chunk_size=3, progress=False)
    local = convert(src, tmp_path / "local", settings, progress=False)
    assert (remote.converted, remote.failed, remote.exit_code()) == (10, 1, 1)
    for i in range(10):
        rel = f"{i % 3}/{i}.npz"
        assert (tmp_path / "ray" / rel).read_bytes() == (tmp_path / "local" / rel).read_bytes()
    # The CLI flag takes the same path (the running instance is reused).
    from megaevent.cli import main

    assert main(["convert", str(src), str(tmp_path / "cli"), "--ray", "--format", "npz", "--size", "40x30", "--variant", "saccade", "--seed", "5", "--no-progress"]) == 1
    assert (tmp_path / "cli" / "1/4.npz").read_bytes() == (tmp_path / "local" / "1/4.npz").read_bytes()
    read = lambda d: sorted(json.loads(x)["source"] + json.loads(x)["status"] for x in (d / "manifest.jsonl").read_text().splitlines())  # noqa: E731
    assert read(tmp_path / "ray") == read(tmp_path / "local")


def test_no_ray_cluster_is_an_error_not_a_traceback(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture) -> None:
    from megaevent.cli import main

    def no_cluster(address=None, **_kw):
        raise ConnectionError("Could not find any running Ray instance. Please specify the one to connect to by setting `address`.")

    monkeypatch.setattr(ray, "is_initialized", lambda: False)
    monkeypatch.setattr(ray, "init", no_cluster)
    src = tmp_path / "src"
    src.mkdir()
    (src / "a.jpg").write_bytes(_core.encode_jpeg(scene(1, 48, 64), 90))
    assert main(["convert", str(src), str(tmp_path / "out"), "--ray", "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("megaevent convert: error: Ray at auto: cannot connect: Could not find any running Ray instance"), err
    assert "Traceback" not in err


def test_workers_is_refused_before_ray_starts(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    # convert's own `workers` used to collide with the one convert_ray passes, after ray.init.
    from megaevent.convert import ConvertError
    from megaevent.convert.ray import convert_ray

    monkeypatch.setattr(ray, "is_initialized", lambda: False)
    monkeypatch.setattr(ray, "init", lambda **_: pytest.fail("Ray was started"))
    with pytest.raises(ConvertError, match="cpus_per_task .* not workers"):
        convert_ray(tmp_path, tmp_path / "out", Settings(), workers=2)
