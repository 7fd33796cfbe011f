"""One door to read a model file of any architecture: `load_model` dispatches on the file's format.

LSS-NL files (`jbc.models.lss_nl.save_lss_nl`, format ``jbc.lss_nl``) and
ENC-DEC files (`jbc.models.enc_dec.save_enc_dec`, format ``jbc.enc_dec``)
carry their format as a root attribute; the architecture's own loader then
checks everything else. The neural module (and Flax) is imported only when
an ENC-DEC file is read.
"""

from __future__ import annotations

from jbc._hdf5 import open_checked

__all__ = ["MODEL_FORMATS", "load_model"]

#: File format -> (module, loader) of each architecture.
MODEL_FORMATS = {"jbc.lss_nl": ("jbc.models.lss_nl", "load_lss_nl"),
                 "jbc.enc_dec": ("jbc.models.enc_dec", "load_enc_dec")}


def load_model(path) -> tuple[object, dict]:
    """``(predictor, metadata)`` of the model file ``path``, whichever architecture wrote it.

    Raises:
      ValueError: no such file, not HDF5, a format that is no jbc model (the message names the formats
        it reads), or what the architecture's loader refuses.
    """
    import importlib

    with open_checked(path, "load_model") as f:
        fmt = f.attrs.get("format")
    if fmt not in MODEL_FORMATS:
        raise ValueError(f"load_model: {path}: format attribute is {fmt!r}, expected a jbc model file "
                         f"({', '.join(sorted(MODEL_FORMATS))})")
    module, loader = MODEL_FORMATS[fmt]
    return getattr(importlib.import_module(module), loader)(path)
