"""The identification verdict a parameter file records (``status``: ok, warning, failed) and
the policy of the commands that build on it: a ``failed`` file is refused unless forced."""

from __future__ import annotations

import os
from pathlib import Path

from .errors import InputError, shown
from .jsonfiles import data_path
from .plant_files import DEFAULT_PARAMS_FILE, read_params_document


#: The identification verdicts a params.json written by ``hydroarc identify`` records.
PARAMS_STATUSES = ("ok", "warning", "failed")


class FailedParamsError(InputError):
    """A parameter file whose identification verdict is ``failed`` was handed to a command
    that builds on it (tune, pipeline) without ``force``. An :class:`InputError` (exit 2)."""

    def __init__(self, message: str, path=None, reasons=()):
        self.reasons = list(reasons)
        super().__init__(message, path, "status")


def params_status(params=None) -> tuple:
    """``(status, reasons)`` recorded in a parameter file (``hydroarc identify`` writes them:
    ``"ok"``, ``"warning"`` or ``"failed"`` and one sentence per reason). ``(None, [])`` for a
    file without a verdict (the bundled plant, a hand-written file) and for in-memory
    ``PlantParams``. ``params``: a path, a loaded document (dict), ``PlantParams`` or None.
    A ``status`` that is not one of :data:`PARAMS_STATUSES`, or ``reasons`` that are not a
    list of strings, raise :class:`InputError` naming the file and the field."""
    doc, path = read_params_document(params)
    where = path if path is not None else "<params document>"
    if doc is None or "status" not in doc:
        return None, []
    status = doc["status"]
    if status not in PARAMS_STATUSES:
        raise InputError(f"unknown identification verdict {shown(status)}; valid: "
                         f"{', '.join(PARAMS_STATUSES)}", where, "status")
    reasons = doc.get("reasons", [])
    if not isinstance(reasons, list) or not all(isinstance(r, str) for r in reasons):
        raise InputError("expected a list of strings (the verdict's reasons)", where, "reasons")
    return status, list(reasons)


def check_params_status(params=None, force: bool = False) -> list:
    """Refuse a parameter file whose identification verdict is ``failed``.

    The one check that ``hydroarc tune``, ``hydroarc pipeline`` (and ``simulate`` /
    ``compare``, which only warn) run before they build on a ``params.json``:

    * ``status: "failed"`` (identify's verdict: the model does not describe the logs, a unit
      slip, nothing identifiable, an estimate at a plausibility bound, a failed stage) raises
      :class:`FailedParamsError` (an :class:`InputError`: exit 2 in the CLI) naming the file
      and the reasons recorded in it, unless ``force`` is true; then it is returned as a
      warning.
    * ``status: "warning"``: passes; the warning and its reasons are returned.
    * ``"ok"``, no verdict (the bundled plant, a hand-written file), in-memory ``PlantParams``:
      passes with nothing to say.

    ``params``: a params.json path, its loaded document, ``PlantParams`` or None (bundled).
    Returns the warning lines for the caller to show (empty when there is nothing to say).
    """
    status, reasons = params_status(params)
    if status is None or status == "ok":
        return []
    path = (Path(params) if isinstance(params, (str, os.PathLike))
            else data_path(DEFAULT_PARAMS_FILE) if params is None else None)
    name = str(path) if path is not None else "the parameter document"
    listed = "; ".join(reasons) if reasons else "no reasons recorded"
    if status == "failed" and not force:
        raise FailedParamsError(
            f"the identification verdict recorded in this file is 'failed' ({listed}): these "
            "parameters do not describe the logged plant; re-identify (see the identify "
            "report), or pass --force (force=True) to use them anyway", path, reasons)
    if status == "failed":
        return [f"{name}: the identification verdict is 'failed' ({listed}); used anyway "
                "because of --force"]
    return [f"{name}: the identification verdict is 'warning' ({listed})"]

