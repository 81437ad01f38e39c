"""The ``ocra`` command and its built-in jobs (``ocra demo``, ``ocra live``)."""
