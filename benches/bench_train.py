"""Training throughput: the data pipeline, ours vs the authors', the on-the-fly I2E stream, and a
``tiny`` step, in one run.

    python -m benches.bench_train [--quick] [--json out.json]

(a) per core (one thread everywhere): 224 x 224 accumulate PNG frames -> the training batch.
    Ours: Rust PNG decode, then one Rust call for noise (v8), swap, RandomResizedCrop (bicubic,
    antialias) and Normalize (:class:`megaevent.train.Augment`). Peers: the authors' (PIL decode,
    ToTensor (torchvision when installed, else the same in plain torch), their noise written in
    torch, swap, RandomResizedCrop (torchvision when installed, else ``F.interpolate``),
    Normalize), and our previous pipeline (Rust noise, then the crop and resize in torch, sample
    by sample). Same frames, interleaved repeats in random order; medians, and the median of the
    per-repeat ratios.
(b) the on-the-fly I2E stream from 640 x 480 JPEGs on every core: read, decode, bicubic resize to
    224, saccade I2E, accumulate (:func:`megaevent.train.load_draw`, one Rust call per draw),
    then with the augmentation; the peer is the previous path (a Python thread pool decoding and
    resizing image by image, then one I2E call). Where the time goes: the CPU time per stage of
    the same conversion on one thread (``convert_batch``'s timings).
(c) seconds per step of the ``tiny`` preset on the CPU (P 16 x K 4, one stream, data excluded).
Not a test: shared machines are noisy; the figures go in notes.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from benches.bench_frames import interleaved_runs

import torch  # noqa: E402
import torch.nn.functional as F  # noqa: E402

from megaevent import _core, i2e  # noqa: E402
from megaevent.noise import inject_noise  # noqa: E402
from megaevent.noise import PRESETS  # noqa: E402
from megaevent.samples import scene  # noqa: E402
from megaevent.train import Augment, PKSampler, StreamConfig, crop_box, load_draw, open_stream, preset  # noqa: E402
from megaevent.train.augment import resize  # noqa: E402
from megaevent.train.batches import _pool  # noqa: E402
from megaevent.train.loop import Trainer, resolve  # noqa: E402
from megaevent.train.synthetic import write_places  # noqa: E402

MEAN, STD = (0.97, 0.95, 0.97), (0.12, 0.16, 0.12)


def their_noise(x: torch.Tensor, g: torch.Generator) -> torch.Tensor:
    """Brief §4 in torch, as the authors' transform does it on a (3, H, W) tensor in [0, 1]."""
    p = PRESETS["v8"]
    u = lambda lo, hi: float(lo + (hi - lo) * torch.rand((), generator=g))  # noqa: E731
    x = 1 - u(*p.gain) * (1 - x)
    h, w = x.shape[-2:]
    x = torch.where(torch.rand(h, w, generator=g) < u(*p.dropout), torch.ones_like(x), x)
    v = (1 - x).amax(0)
    small = float(v[v > 0].min()) if bool((v > 0).any()) else 1 / 255
    spur = torch.rand(h, w, generator=g) < u(*p.spurious)
    on = torch.rand(h, w, generator=g) < 0.5
    x = x.clone()
    x[1][spur] = 1 - small
    x[0][spur & ~on] = 1 - small
    x[2][spur & on] = 1 - small
    return x.clamp_(0, 1)


def their_pipeline(paths, size: int):
    from PIL import Image

    try:
        from torchvision import transforms as T

        to_tensor, rrc = T.ToTensor(), T.RandomResizedCrop(size, scale=(0.5, 1.0), interpolation=T.InterpolationMode.BICUBIC)
        normalize = T.Normalize(MEAN, STD)
    except ImportError:
        to_tensor = lambda im: torch.from_numpy(np.asarray(im).copy()).permute(2, 0, 1).float().div(255)  # noqa: E731
        normalize = lambda x: (x - torch.tensor(MEAN).view(3, 1, 1)) / torch.tensor(STD).view(3, 1, 1)  # noqa: E731

        def rrc(x):
            return F.interpolate(x[None, :, 10:200, 5:210], size=(size, size), mode="bicubic", antialias=True)[0]
    g = torch.Generator().manual_seed(0)

    def run():
        out = []
        for p in paths:
            x = their_noise(to_tensor(Image.open(p).convert("RGB")), g)
            if torch.rand((), generator=g) < 0.5:
                x = x.flip(0)
            out.append(normalize(rrc(x)))
        return torch.stack(out)
    return run


def our_pipeline(paths, size: int):
    aug = Augment(preset("vits14").augment, size, MEAN, STD, seed=0)

    def run():
        frames = [_core.decode_image(Path(p).read_bytes()) for p in paths]
        return aug(frames, 0)
    return run


def previous_pipeline(paths, size: int):
    """Our pipeline before the fused kernel: Rust decode and noise, then swap, crop and resize in
    torch sample by sample, then Normalize."""
    aug = Augment(preset("vits14").augment, size, MEAN, STD, seed=0)

    def run():
        frames = [_core.decode_image(Path(p).read_bytes()) for p in paths]
        out = torch.empty((len(frames), 3, size, size), dtype=torch.float32)
        for i, x in enumerate(inject_noise(np.stack(frames), aug.cfg.noise, aug.seed)):
            rng = np.random.default_rng([aug.seed, i, 0xA06])
            if rng.random() < aug.cfg.swap_p:
                x = x[..., ::-1]
            top, left, h, w = crop_box(rng, x.shape[0], x.shape[1], aug.cfg.crop_scale, aug.cfg.crop_ratio)
            crop = torch.from_numpy(np.ascontiguousarray(x[top:top + h, left:left + w])).permute(2, 0, 1)[None]
            out[i] = resize(crop, size)[0]
        return out.sub_(aug.mean).div_(aug.std)
    return run


def medians(runs, images: int) -> dict:
    return {k: images / float(np.median(v)) for k, v in runs.items()}


def ratio(runs, ours: str, peer: str) -> float:
    """Median over repeats of peer time / our time (both ran moments apart)."""
    return float(np.median(np.array(runs[peer]) / np.array(runs[ours])))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    n, repeat = (32, 3) if args.quick else (128, 5)
    results = {}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        # (a) per core
        imgs = np.stack([scene(i, 224, 224) for i in range(n)])
        frames = i2e.to_frames(imgs, "accumulate", "saccade", seed=0)
        paths = []
        for i, f in enumerate(frames):
            paths.append(tmp / f"{i:04d}.png")
            paths[-1].write_bytes(_core.encode_png(f, "fast"))
        torch.set_num_threads(1)
        os.environ["RAYON_NUM_THREADS"] = "1"  # read by a fresh pool; (a) runs in a child to honour it
        code = ("import sys, json; sys.argv=['x']; import benches.bench_train as b; "
                "print(json.dumps(b.per_core(%r, %d)))" % ([str(p) for p in paths], repeat))
        import subprocess

        res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=dict(os.environ),
                             cwd=Path(__file__).resolve().parents[1])
        if res.returncode:
            sys.exit(res.stderr)
        per = json.loads(res.stdout.strip().splitlines()[-1])
        results["pipeline_per_core"] = per
        print(f"(a) data pipeline, one core, {n} frames of 224 x 224 -> 224 (median of {repeat}, interleaved)")
        for k in ("ours", "previous", "theirs"):
            print(f"  {k:<9} {per[k]:8.0f} images/s")
        print(f"  ratio     {per['ratio']:8.1f}x ours vs theirs (median per repeat; previous: {per['ratio_previous']:.1f}x; "
              f"torchvision: {per['torchvision']})")
        # (b) the on-the-fly I2E stream from 640 x 480 JPEGs, every core
        torch.set_num_threads(os.cpu_count() or 1)
        jpegs = tmp / "jpegs"
        for p in range(16):
            for v in range(4):
                path = jpegs / f"place{p:03d}" / f"{v}.jpg"
                path.parent.mkdir(parents=True, exist_ok=True)
                path.write_bytes(_core.encode_jpeg(scene(100 * p + v, 480, 640), 90))
        s = open_stream(StreamConfig(path=str(jpegs), input="rgb", frame_size=224), 0, min_images=4)
        sampler = PKSampler(s, 0, 16, 4, seed=0)
        aug = Augment(preset("vits14").augment, 224, MEAN, STD, seed=0)
        step = [0]

        def stream_frames():
            step[0] += 1
            return load_draw(s, sampler, step[0], 0, 1, seed=0, max_tries=4)

        def stream_batch():
            d = stream_frames()
            return aug(d["frames"], d["first_sample"])

        def previous_frames():
            step[0] += 1
            draw = sampler.draw(step[0], 0, 1)
            decoded = list(_pool().map(lambda f: s.read(int(f)), draw.files.reshape(-1)))
            return s.to_frames(decoded, draw.first_sample, 0)

        runs, _ = interleaved_runs({"i2e": stream_frames, "i2e+augment": stream_batch, "previous i2e": previous_frames},
                                   repeat)
        results["i2e_stream"] = medians(runs, 64)
        results["i2e_stream"]["ratio_previous"] = ratio(runs, "i2e", "previous i2e")
        print(f"(b) on-the-fly I2E stream, 640 x 480 JPEG -> 224 saccade frames, {os.cpu_count()} cores "
              f"(median of {repeat}, interleaved)")
        for k in ("i2e", "i2e+augment", "previous i2e"):
            print(f"  {k:<13} {results['i2e_stream'][k]:8.0f} images/s")
        print(f"  ratio         {results['i2e_stream']['ratio_previous']:8.1f}x i2e vs previous i2e (median per repeat)")
        # CPU time of the whole process (every thread) per image: unlike wall time, it does not
        # grow when other processes take the cores, so it says what idle cores would give.
        for name, fn in (("i2e", stream_frames), ("previous i2e", previous_frames)):
            cpu0, wall0 = time.process_time(), time.perf_counter()
            for _ in range(repeat):
                fn()
            cpu_ms = (time.process_time() - cpu0) / (64 * repeat) * 1e3
            results["i2e_stream"][f"{name} cpu_ms"] = cpu_ms
            print(f"  {name:<13} {cpu_ms:8.2f} ms CPU per image: {1e3 / cpu_ms * (os.cpu_count() or 1):.0f} images/s "
                  f"on {os.cpu_count()} idle cores (wall {64 * repeat / (time.perf_counter() - wall0):.0f} images/s now)")
        files = [s.path(i) for i in range(len(s.files))]
        opts = _core.ConvertOptions(size=(224, 224), variant="saccade", output="png", png_compression="fast", overwrite=True)
        _core.convert_batch(files, [tmp / "cpu" / f"{i}.png" for i in range(len(files))], list(range(len(files))), opts, workers=1)
        cpu = _core.convert_batch(files, [tmp / "cpu" / f"{i}.png" for i in range(len(files))], list(range(len(files))),
                                  opts, workers=1)[4]
        stages = {k: float(np.median(cpu[:, j])) / 1e6 for j, k in enumerate(_core.convert_stages())}
        results["i2e_stage_cpu_ms"] = stages
        busy = sum(stages[k] for k in ("read", "decode", "resize", "i2e"))
        print(f"  CPU per image, one thread: read {stages['read']:.2f} ms, decode {stages['decode']:.2f}, resize "
              f"{stages['resize']:.2f}, I2E + frame {stages['i2e']:.2f} = {busy:.2f} ms: at most "
              f"{1e3 / busy * (os.cpu_count() or 1):.0f} images/s on {os.cpu_count()} idle cores")
        # (c) tiny step
        write_places(tmp / "places", range(20), 4, size=128)
        cfg = resolve("tiny", streams=[tmp / "places"], steps=100, seed=0, overrides=["data.workers=0", "run.tensorboard=false"])
        tr = Trainer(cfg, tmp / "run", resume=None, progress=False)
        from megaevent.train import StepBatches

        data = StepBatches(tr.streams, tr.samplers, tr.augment, 0, 10, 0, 1, 0, 4)
        batches = [data[i] for i in range(4)]
        tr.train_step([batches[0]])
        times = []
        for b in batches[1:] * 2:
            t = time.perf_counter()
            tr.train_step([b])
            times.append(time.perf_counter() - t)
        load = []
        for i in range(4, 7):
            t = time.perf_counter()
            data[i]
            load.append(time.perf_counter() - t)
        results["tiny"] = {"step_s": min(times), "step_s_median": float(np.median(times)), "data_s": min(load),
                           "threads": torch.get_num_threads()}
        print(f"(c) tiny step on the CPU ({torch.get_num_threads()} threads, 64 images of 112 px): "
              f"{min(times):.3f} s (median {np.median(times):.3f}); loading the batch {min(load):.3f} s")
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2) + "\n")


def per_core(paths, repeat: int) -> dict:
    torch.set_num_threads(1)
    try:
        import torchvision  # noqa: F401

        tv = True
    except ImportError:
        tv = False
    runs, _ = interleaved_runs({"ours": our_pipeline(paths, 224), "previous": previous_pipeline(paths, 224),
                                "theirs": their_pipeline(paths, 224)}, repeat)
    return {**medians(runs, len(paths)), "ratio": ratio(runs, "ours", "theirs"),
            "ratio_previous": ratio(runs, "previous", "theirs"), "torchvision": tv}


if __name__ == "__main__":
    main()
