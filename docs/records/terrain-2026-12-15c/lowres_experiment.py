# The context experiment of docs/unmarked.md (issue 10 status): the U-Net trained on the
# renders halved to RESxRES for BUDGET seconds; prints the validation loss per 50-step epoch and
# the final pixel metrics. Run from the repository root:
#   .venv/bin/python docs/records/terrain-2026-12-15c/lowres_experiment.py BASE DEPTH BUDGET_S RES CROP BATCH
# measured: 8 4 480 256 128 32 and 8 5 480 256 192 16 (logs beside this file).
import sys
import time

import cv2
import numpy as np
import tensorflow as tf

from touchdownd.train.classifier import _crops, _metrics, build_unet, load_split

keras = tf.keras
base = int(sys.argv[1])
depth = int(sys.argv[2])
budget = float(sys.argv[3])
res = int(sys.argv[4])
crop = int(sys.argv[5])
batch = int(sys.argv[6])
keras.utils.set_random_seed(0)
tr_x, tr_y = load_split("runs/autzen-data", "train")
va_x, va_y = load_split("runs/autzen-data", "val")


def ds(x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    if res == 512:
        return x, y
    return (
        np.stack([cv2.resize(i, (res, res), interpolation=cv2.INTER_AREA) for i in x]),
        np.stack([cv2.resize(m.astype(np.uint8) * 255, (res, res), interpolation=cv2.INTER_AREA) >= 128 for m in y]),
    )


tr_x, tr_y = ds(tr_x, tr_y)
va_x, va_y = ds(va_x, va_y)
m = build_unet(base, depth)
m.compile(optimizer=keras.optimizers.Adam(5e-4), loss="categorical_crossentropy")
rng = np.random.default_rng(0)
pick = np.linspace(0, len(va_x) - 1, 160).astype(int)
vi = va_x[pick][..., None].astype(np.float32) / 255
vt = np.stack([va_y[pick], ~va_y[pick]], -1).astype(np.float32)
t0 = time.perf_counter()
ep = 0
while time.perf_counter() - t0 < budget:
    ls = [float(m.train_on_batch(*_crops(tr_x, tr_y, rng, crop, batch))) for _ in range(50)]
    ep += 1
    vl = float(m.evaluate(vi, vt, batch_size=8, verbose=0))
    print(f"ep {ep} t {time.perf_counter() - t0:.0f} loss {np.mean(ls):.4f} val {vl:.4f}", flush=True)
p = m.predict(va_x[..., None].astype(np.float32) / 255, batch_size=8, verbose=0)[..., 0]
print(_metrics(p, va_y))
