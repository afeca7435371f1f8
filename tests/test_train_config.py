"""Training config: presets reproduce the released recipes, bad configs are refused naming the key,
``--set`` overrides are parsed by type, and the command line fails with exit 2, never a traceback."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("pytorch_metric_learning")
yaml = pytest.importorskip("yaml")

from megaevent.model.config import BACKBONES, INFERENCE_SIZE, TRAINING_SIZE  # noqa: E402
from megaevent.noise import PRESETS as NOISE_PRESETS  # noqa: E402
from megaevent.train import ConfigError, TrainConfig, load_config, preset  # noqa: E402
from megaevent.train.config import PLACE_OFFSET, architecture  # noqa: E402

REPO = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("name,blocks", [("vits14", 4), ("vitb14", -1)])
def test_released_presets(name: str, blocks: int) -> None:
    c = preset(name)
    assert c.model.vit == BACKBONES[name]
    assert [s.kind for s in c.data.streams] == ["gsv_cities", "sfxl_frontal", "sfxl_lateral", "msls", "megascenes", "scannet"]
    assert (c.data.places_per_batch, c.data.images_per_place, c.data.image_size) == (64, 4, TRAINING_SIZE)
    assert c.data.places_per_batch * c.data.images_per_place * len(c.data.streams) == 1536
    assert [s.max_images for s in c.data.streams] == [0, 0, 0, 64, 64, 0]
    assert (c.optim.lr, c.optim.encoder_lr_scale, c.optim.weight_decay) == (5e-5, 0.1, 1e-3)
    assert (c.optim.steps, c.optim.warmup, c.optim.clip) == (2000, 500, 1.0)
    assert c.run.amp and c.run.grad_checkpointing
    assert c.trainable.blocks == blocks and c.trainable.patch_embed and c.trainable.norms and not c.trainable.tokens
    assert c.augment.noise == "v8" and NOISE_PRESETS["v8"].dropout == (0.0, 0.8)
    assert c.augment.swap_p == 0.5 and c.augment.crop_scale == (0.5, 1.0)
    assert c.model.image_size == INFERENCE_SIZE and c.validate.every == 250 and c.validate.at_start
    assert PLACE_OFFSET == 100_000_000


def test_tiny_preset_is_small_and_trains_everything() -> None:
    c = preset("tiny")
    assert c.model.vit.embed_dim <= 192 and c.model.vit.depth <= 4
    assert c.data.image_size % 14 == 0 and c.model.image_size % 14 == 0
    assert (c.data.image_size // 14) ** 2 > c.model.salad.num_clusters
    assert c.trainable.blocks == -1 and c.trainable.tokens and c.init.encoder is None and c.init.head is None


@pytest.mark.parametrize("data,key", [
    ({"optim": {"lrr": 1.0}}, "optim.lrr"),
    ({"optim": {"lr": "fast"}}, "optim.lr"),
    ({"optim": {"steps": 2.5}}, "optim.steps"),
    ({"run": {"amp": 1}}, "run.amp"),
    ({"data": {"image_size": 100}}, "data.image_size"),
    ({"model": {"image_size": 320}}, "model.image_size"),
    ({"data": {"image_size": 112}}, "data.image_size"),  # 64 patches for 64 clusters
    ({"data": {"streams": [{"kind": "flickr"}]}}, "data.streams.0.kind"),
    ({"data": {"streams": [{"path": "x", "colour": 1}]}}, "data.streams.0.colour"),
    ({"augment": {"noise": "loud"}}, "augment.noise"),
    ({"augment": {"crop_scale": [0.5]}}, "augment.crop_scale"),
    ({"model": {"vit": {"depth": "twelve"}}}, "model.vit.depth"),
    ({"data": {"images_per_place": 1}}, "data.images_per_place"),
    ({"trainable": {"blocks": 13}}, "trainable.blocks"),
    ({"run": {"device": "tpu"}}, "run.device"),
    ({"nonsense": {}}, "nonsense"),
])
def test_bad_configs_name_the_key(data: dict, key: str) -> None:
    with pytest.raises(ConfigError) as err:
        load_config(data)
    assert str(err.value).startswith(key), str(err.value)


def test_overrides_are_parsed_by_type() -> None:
    c = load_config(preset_name="tiny", overrides=[
        "optim.lr=1e-4", "optim.steps=50", "run.amp=true", "run.milestones=[10, 20]", "augment.noise=null",
        "augment.crop_scale=[0.6, 1]", "data.mean=[0.9, 0.9, 0.9]", "data.std=[0.1, 0.1, 0.1]"])
    assert c.optim.lr == 1e-4 and isinstance(c.optim.lr, float)
    assert c.optim.steps == 50 and c.run.amp is True and c.run.milestones == [10, 20]
    assert c.augment.noise is None and c.augment.crop_scale == (0.6, 1.0) and c.data.mean == (0.9, 0.9, 0.9)
    c = load_config({"data": {"streams": [{"path": "a"}, {"path": "b"}]}}, preset_name="tiny",
                    overrides=["data.streams.1.input=rgb", "data.streams.1.variant=published"])
    assert (c.data.streams[1].input, c.data.streams[1].variant, c.data.streams[0].input) == ("rgb", "published", "auto")
    for bad, key in [("optim.lr=abc", "optim.lr"), ("optim.steps=1.5", "optim.steps"), ("run.amp=maybe", "run.amp"),
                     ("optim.nope=1", "optim.nope"), ("data.image_size=113", "data.image_size"),
                     ("data.streams.3.path=x", "data.streams.3.path"), ("lr", "lr")]:
        with pytest.raises(ConfigError) as err:
            load_config(preset_name="tiny", overrides=[bad])
        assert str(err.value).startswith(key), str(err.value)


def test_yaml_file_with_preset_and_round_trip(tmp_path: Path) -> None:
    path = tmp_path / "run.yaml"
    path.write_text("preset: tiny\noptim:\n  lr: 5e-4\n  warmup: 10\ndata:\n  streams:\n    - path: places/\n")
    c = load_config(path)
    assert c.preset == "tiny" and c.optim.lr == 5e-4 and c.optim.warmup == 10 and c.data.streams[0].path == "places/"
    assert c.model == preset("tiny").model  # the preset's keys stay
    again = load_config(yaml.safe_load(c.to_yaml()))
    assert again == c and isinstance(again, TrainConfig)
    assert architecture(c.to_dict())["model.vit.depth"] == c.model.vit.depth
    (tmp_path / "bad.yaml").write_text("optim: [1, 2]\n")
    with pytest.raises(ConfigError, match="optim"):
        load_config(tmp_path / "bad.yaml")


def _cli(capsys: pytest.CaptureFixture, *args: str) -> "tuple[int, str, str]":
    """``megaevent ARGS`` in this process (argparse errors exit through SystemExit)."""
    from megaevent.cli import main

    try:
        code = main(list(args))
    except SystemExit as exc:
        code = int(exc.code or 0)
    out, err = capsys.readouterr()
    return code, out, err


def test_cli_bad_arguments_exit_2_without_traceback(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    stream = tmp_path / "places"
    stream.mkdir()
    cases = [
        (["train", str(tmp_path / "o"), "--stream", str(tmp_path / "missing")], "missing"),
        (["train", str(tmp_path / "o"), "--stream", str(stream), "--set", "data.image_size=100"], "data.image_size"),
        (["train", str(tmp_path / "o"), "--stream", str(stream), "--preset", "huge"], "preset"),
        (["train", str(tmp_path / "o"), "--stream", str(stream), "--steps", "-3"], "--steps"),
        (["train", str(tmp_path / "o"), "--stream", str(stream)], "no images"),
        (["export", str(tmp_path / "none.pt"), str(tmp_path / "m")], "does not exist"),
    ]
    for args, needle in cases:
        code, _, err = _cli(capsys, *args)
        assert code == 2, (args, err)
        assert f"megaevent {args[0]}: error:" in err and needle in err, err
        assert "Traceback" not in err
    # and once as a real process: the exit status and stderr a user sees
    res = subprocess.run([sys.executable, "-m", "megaevent", "train", str(tmp_path / "o"), "--stream", str(stream),
                          "--set", "optim.lr=fast"], capture_output=True, text=True, cwd=REPO, timeout=300)
    assert res.returncode == 2 and "megaevent train: error: optim.lr" in res.stderr and "Traceback" not in res.stderr


def test_cli_print_config(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    code, out, err = _cli(capsys, "train", str(tmp_path / "o"), "--preset", "tiny", "--stream", str(tmp_path), "--steps", "7",
               "--set", "optim.lr=2e-3", "--print-config")
    assert code == 0, err
    c = load_config(yaml.safe_load(out))
    assert c.optim.steps == 7 and c.optim.lr == 2e-3 and c.data.streams[0].path == str(tmp_path)
