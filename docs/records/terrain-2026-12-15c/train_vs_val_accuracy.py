# The shipped int8 model on 200 training and 200 validation renders (docs/unmarked.md):
#   .venv/bin/python docs/records/terrain-2026-12-15c/train_vs_val_accuracy.py
import numpy as np

from touchdownd.perception.classifier import TerrainClassifier
from touchdownd.train.classifier import _metrics, load_split

q = TerrainClassifier(None, threads=2)
for split in ("train", "val"):
    x, y = load_split("runs/autzen-data", split)
    idx = np.linspace(0, len(x) - 1, 200).astype(int)
    p = np.stack([q.predict(x[i]) for i in idx])
    print(split, _metrics(p, y[idx]))
