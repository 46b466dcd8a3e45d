"""The optional extras of tooling that never flies, and the one guard for them (``require``).

The aircraft's install (``pip install touchdownd``, ``systemd/install.sh``) carries only what
flies. Commands that need more import it through ``require``, lazily, at the point of use: a
missing one is ``MissingExtra``, which ``touchdownd``'s ``main`` says in one line naming the
extra to install (exit code 2), never a traceback. The extras (``[project.optional-dependencies]``
in pyproject.toml) this module guards:

* ``plot`` (matplotlib, headless Agg backend): the PNGs of ``touchdownd plot``, the demos'
  ``plot.png`` (skipped with a note without it: ``touchdownd.plot.plot_run``) and the training
  curve of ``touchdownd train classifier``;
* ``terrain`` (laspy, and lazrs for LAZ decompression): reading LAS/LAZ surveys
  (``touchdownd terrain build``, ``bench terrain``, ``bench terrain-render``, and the unmarked
  scenario of ``demo`` and ``bench landing`` when the survey's terrain model is not cached yet).

The other extras (``train``, ``psdk``, ``test``, ``docs``) are described in pyproject.toml.
"""

from __future__ import annotations

import importlib
from types import ModuleType

# what each extra guarded here is for, and the modules it brings (pyproject.toml's lists)
EXTRAS: dict[str, tuple[str, tuple[str, ...]]] = {
    "plot": ("flight-log, ground-map and training-curve PNGs", ("matplotlib",)),
    "terrain": ("reading LAS/LAZ terrain surveys", ("laspy", "lazrs")),
}


class MissingExtra(ImportError):
    """A tooling command needs an optional extra that is not installed. ``str()`` is the one line
    to show: what needs it, the extra and the ``pip install`` that brings it."""

    def __init__(self, module: str, extra: str, what: str) -> None:
        self.module, self.extra, self.what = module, extra, what
        super().__init__(
            f"{what} needs the '{extra}' extra: pip install 'touchdownd[{extra}]' ({module} is not installed)",
            name=module,
        )


def require(module: str, extra: str, what: str) -> ModuleType:
    """Import ``module`` (e.g. ``"laspy"``) and return it; if it is not installed, raise
    ``MissingExtra`` naming ``extra`` (a key of ``EXTRAS``) and ``what`` needs it ("reading a
    LAS/LAZ survey"). Only the module's own absence counts: a module it imports missing (a
    broken install of the extra) propagates as it is, with its traceback."""
    if module not in EXTRAS.get(extra, ("", ()))[1]:
        raise LookupError(f"{module!r} is not a module of the extra {extra!r} (touchdownd.extras.EXTRAS)")
    try:
        return importlib.import_module(module)
    except ModuleNotFoundError as e:  # (also what a module blocked with None in sys.modules raises)
        if e.name != module:
            raise
        raise MissingExtra(module, extra, what) from e
