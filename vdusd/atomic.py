"""Write outputs through a temporary file in the destination folder, renamed into place.

The implementation is :mod:`vdusd.output_guard` (one guard for every write); these names stay
for the writers that import them. Pass ``stage=`` (the input stage) so the output is also
checked against every layer it uses."""

from __future__ import annotations

from vdusd.output_guard import (
    OutputGuard,
    atomic_output,
    check_output_path,
    export_layer,
    make_folders,
    protect_file,
    temp_path,
)

__all__ = ["OutputGuard", "atomic_output", "check_output_path", "export_layer", "make_folders",
           "protect_file", "temp_path"]
