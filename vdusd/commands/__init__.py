"""Sub-commands of the `vdusd` CLI, one module each (see vdusd.cli)."""
