"""The library's version (``squeeze_jax.__version__``), where every layer can read it
(the keypoint dataset records it in ``meta.json``)."""

__version__ = "0.1.0"
