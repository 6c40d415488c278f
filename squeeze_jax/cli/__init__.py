"""The command lines, the top layer: each module has ``main(argv=None) -> int``, which parses
the arguments, calls the library and prints. The top-level scripts (``train.py``,
``eval.py``, ``distill.py``, ``calibrate.py``, ``make_dataset.py``, ``train_keypoints.py``)
and the installed commands (``squeeze-train``, ``squeeze-eval``, ...) both call it."""
