"""The ``era`` command: one module per command group (``main`` builds the parser from them), flags
generated from the config dataclasses (``flags``)."""
