"""Perception work done on a workstation, never on the drone.

Synthetic datasets rendered with the SITL's renderer (``datasets``), augmentations (``augment``),
array loading (``data``), training (``train``), Table II evaluation (``evaluate``, with its
statistics in ``eval_stats`` and its perturbations in ``robustness``), MAC / parameter counts
(``counting``), ONNX export (``export``), GAP8-style int8 quantization (``quantize``) and their
command line (``cli``). The onboard side (models, runtime detector) is one folder up and
never imports this one.
"""
