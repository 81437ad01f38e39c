"""Batch retargeting of recorded motion datasets (installed as ``ocra_torch.offline``)."""
