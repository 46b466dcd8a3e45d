"""Unmarked ground: real terrain surveys turned into what the classifier and the geometric check need.

``survey``: reading a LiDAR survey (LAS/LAZ), its orthophoto and water
polygons, in the survey's own coordinate reference system (CRS) units.
``model``: the gridded terrain (height, grey, valid mask, water) in metres,
its file format and previews. ``labels``: the source's geometric safety rule
(verticality, surface variation, water) on that grid.
"""
