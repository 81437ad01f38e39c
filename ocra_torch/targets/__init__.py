"""The human arm as the solver sees it: frames, their checks, normalisation, the demo motion."""
