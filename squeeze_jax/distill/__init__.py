"""Distillation of image estimators into jitted surrogates (see ``docs/distill.md``)."""
