"""The JAX/PyRoki reference retargeter and the parity suite (installed as ``ocra_torch.parity``)."""
