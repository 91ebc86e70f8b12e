"""Policies of this plugin, one folder each as in lerobot (``policies/<name>/configuration_*, modeling_*,
processor_*``)."""
