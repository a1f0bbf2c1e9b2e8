"""Sub-commands of the `vdusd` CLI, one module each (see vdusd.cli).

Each module is thin: it parses its arguments (paths as strings become prims here), calls the
library entry point that does the work, and prints that call's result and warnings with
:mod:`vdusd.commands.console`. Library code never prints and never imports this package.

A command imports its library inside ``run()``, not at the top of its module: building the
parser imports every command module, so top-level imports would load every part of the
library (scipy, OpenCV, matplotlib, ...) for every command, ``vdusd --help`` included.
"""
