"""Shared ground, below every other layer: the validity checks (``checks``), SE(3)
(``se3``), small linear algebra (``linalg``), the typed fields and the safe YAML reader of
user files (``schema``), the paper's statistics (``stats``), files that survive a kill
(``io``), figures without a display (``plotting``) and name registries (``registry``).

Nothing here imports another layer."""
