"""CLI registration for the tuning stage: each subcommand module registers itself."""

import importlib

_MODULES = ("tuning.tune_cli", "tuning.sweep_cli", "tuning.export_cli", "tuning.pipeline_cli")


def register(sub):
    for name in _MODULES:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as e:
            if e.name == name:  # not built yet
                continue
            raise
        module.register(sub)
