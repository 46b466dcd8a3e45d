"""Offline training (needs the optional extra: ``pip install -e '.[train]'``, TensorFlow CPU + Keras).

Nothing here is imported by the daemon or the simulator: the trained
classifier ships as a TFLite file that the LiteRT runtime runs.
"""
