"""Writes the seed corpora of the fuzz targets into corpus/<target>/ (not committed: rebuilt
from the shared EVT 2.0 samples and small generated images whenever scripts/fuzz runs)."""
import io
import os
import struct
import sys

import numpy as np
from PIL import Image

root = os.path.dirname(os.path.abspath(__file__))
corpus = os.path.join(root, "..", "corpus")
events_dir = sys.argv[1] if len(sys.argv) > 1 else os.path.join(root, "..", "..", "..", "shared", "data", "events")


def put(target, name, data):
    d = os.path.join(corpus, target)
    os.makedirs(d, exist_ok=True)
    with open(os.path.join(d, name), "wb") as f:
        f.write(data)


def evt2_payload(path):
    with open(path, "rb") as f:
        raw = f.read()
    at = 0
    while raw.startswith(b"%", at):
        at = raw.index(b"\n", at) + 1
    return raw[at:]


rng = np.random.default_rng(0)
evt2 = os.path.join(events_dir, "prophesee_evt2")
for name in sorted(os.listdir(evt2)) if os.path.isdir(evt2) else []:
    payload = evt2_payload(os.path.join(evt2, name))
    for k, start in enumerate(range(0, len(payload) - 4096, len(payload) // 6)):
        ctl = bytes([k % 4, k % 3]) + struct.pack("<qq", int(rng.integers(0, 1 << 40)), int(rng.integers(0, 1 << 40)))
        put("evt2", f"{name}.{k}", ctl + payload[start - start % 4 : start - start % 4 + 2048])

ys, xs = np.mgrid[0:24, 0:32]
grad = np.stack([xs * 8, ys * 10, (xs + ys) * 4], -1).astype(np.uint8)
images = {"rgb": grad, "grey": grad[..., 0], "rgba": np.dstack([grad, grad[..., :1]]), "la": np.dstack([grad[..., 0], grad[..., 1]])}
for mode_name, arr in images.items():
    img = Image.fromarray(arr)
    b = io.BytesIO()
    img.save(b, "PNG")
    put("decode", f"{mode_name}.png", b.getvalue())
    if mode_name in ("rgb", "grey"):
        for q, sub in [(90, 0), (50, 2), (75, 1)]:
            b = io.BytesIO()
            img.save(b, "JPEG", quality=q, subsampling=sub)
            put("decode", f"{mode_name}.q{q}.s{sub}.jpg", b.getvalue())
        b = io.BytesIO()
        img.save(b, "JPEG", quality=80, progressive=True)
        put("decode", f"{mode_name}.progressive.jpg", b.getvalue())
b = io.BytesIO()
Image.fromarray(grad).convert("P").save(b, "PNG")
put("decode", "palette.png", b.getvalue())
b = io.BytesIO()
Image.fromarray((grad[..., 0].astype(np.uint16) * 257)).save(b, "PNG")
put("decode", "grey16.png", b.getvalue())
b = io.BytesIO()
Image.fromarray(grad).convert("CMYK").save(b, "JPEG")
put("decode", "cmyk.jpg", b.getvalue())

for k in range(4):
    put("codec_roundtrip", f"seed{k}", bytes([7 + k * 13, 5 + k * 11, k, k, k * 3]) + grad.tobytes()[: 200 * (k + 1)])
    recs = b"".join(struct.pack("<HHqb", i % 640, i % 480, i * 37, 1 if i % 3 else -1) for i in range(50 * k))
    put("npz_roundtrip", f"seed{k}", struct.pack("<HHB", 480, 640, k) + recs)
    put("i2e", f"seed{k}", bytes([24, 32, k, 1, 0x80, 0x40, 8, 1, 0x30, 0x30, 1, 0x20, 0x20] + [k] * 27) + grad.tobytes()[::7])
    put("frames", f"seed{k}", bytes([64, 48, 13, 0, 3, 2, 3, 4, 8, 12, 2, 1, k, 1, 0x30, 0x30, 0] + [0] * 31) + recs)
