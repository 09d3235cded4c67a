"""The application layer: the ``hydroarc`` command and the end-to-end pipeline.

It sits on top of everything: the core (:mod:`hydroarc_jax`), :mod:`identification` and
:mod:`tuning`. It knows all three; none of them imports it (``tests/test_layers.py`` walks
the imports to keep it so). Every subcommand is a thin layer over a documented library
function: argument parsing, progress display and files are here, the work is below.

Modules: ``cli`` (the parser and exit codes), ``options`` (flags shared by several
subcommands, defined once), one ``*_cmd`` module per subcommand group, ``pipeline`` (logs ->
identify -> tune -> validate -> export -> report) and ``synth_logs`` (synthetic test logs
from the core's closed loop, written in identification's log format).
"""
