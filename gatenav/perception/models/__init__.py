"""The paper's gate-detection networks and their baselines: one module per network.

Which networks there are, their names, aliases, model ids and shipped precisions are the detector
registry's (``gatenav/perception/registry.py``), which names each class here and imports it only
to build one; this package imports no network (nor torch) by itself.

Every network is a torch ``nn.Module`` with a class attribute ``kind`` and maps a (B, 1, 160, 160)
float image in [0, 1] to one tensor: ``regression`` networks give (B, 13) = 8 normalised corner
coordinates, 4 visibility logits and 1 gate-present logit (``decode.REG_*``); ``heatmap`` networks
give (B, 4, 20, 20) corner maps. ``decode`` turns either into pixels, visibility and confidence, in
numpy, the same for the torch and onnxruntime runtimes.
"""
