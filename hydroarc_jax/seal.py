"""The seal of a validation: a fingerprint of everything the gate judged.

The validation gate (:func:`tuning.validate.validate`) writes into the gains file a seal:
one sha256 per component of what it judged (each gain, each plant value, the plant's
structure, the acceptance spec, the reference gains, the control period Ts, the package
version, the verdict), and one sha256 over them all. Every export recomputes the components
from what it is about to export and refuses gains whose seal does not match, naming what
changed (``gains.kp``, ``plant.beta_e``, ``Ts``, ``verdict`` ...). A file that says
``"validated": true`` without a seal was not judged by the gate: it is not validated.

What a seal is not: a signature. Anyone with this package can compute a seal for any file;
the seal makes a verdict stale the moment what it judged changes (an edited gain, another
plant file, another period, a flag set by hand), it does not stop a deliberate forger.

Canonical JSON (:func:`hydroarc_jax.jsonfiles.canonical_json`: sorted keys, repr-exact floats)
makes each hash independent of key order and formatting; the values are those of the files,
so a gains file read back from disk gives the same hashes as the pytree the gate judged.
"""

from __future__ import annotations

from . import __version__, gains_files
from .errors import InputError
from .jsonfiles import sha256_json, to_jsonable
from .params import NUMERIC_FIELDS, PlantParams

SEAL_FORMAT = "hydroarc.seal"
SEAL_VERSION = 1


def gain_values(gains) -> dict:
    """{field: float or list of floats} of a gains pytree, as a gains file holds them (an
    entry left to the plant, NaN in memory, as null: the plant values it resolves to are
    components of their own)."""
    return gains_files.gains_values(gains)


def plant_values(params: PlantParams) -> dict:
    """{field: float} of the plant's numbers, and ``axis``: its structure (geometry kind,
    payload lever arm, lever table, gravity) as the file's blocks ({} for the paper's arm)."""
    from .plant_files import axis_document

    out = {k: float(getattr(params, k)) for k in NUMERIC_FIELDS}
    out["axis"] = axis_document(params.axis)
    return out


def plant_structure(valve_order: int, n_substeps: int) -> dict:
    """The plant's structure the gate simulated (a parameter file's ``model`` block decides
    it: :func:`hydroarc_jax.plant_files.plant_structure_of`)."""
    return {"valve_order": int(valve_order), "n_substeps": int(n_substeps)}


def components(controller: str, gains, params: PlantParams, structure: dict, acceptance,
               reference_gains, Ts: float, version: str, validated: bool) -> dict:
    """{component name: sha256} of what a verdict covers. ``acceptance`` is the spec as the
    gains file records it (``validation.acceptance.spec``), ``reference_gains`` the values the
    gate judged against ({field: value}, or a gains pytree)."""
    ref = reference_gains if isinstance(reference_gains, dict) or reference_gains is None \
        else gain_values(reference_gains)
    out = {"controller": sha256_json(str(controller))}
    for k, v in gain_values(gains).items():
        out[f"gains.{k}"] = sha256_json(v)
    for k, v in plant_values(params).items():
        out[f"plant.{k}"] = sha256_json(v)
    out["plant.structure"] = sha256_json(structure)
    out["acceptance"] = sha256_json(to_jsonable(acceptance, nonfinite_as_null=True))
    out["reference_gains"] = sha256_json(to_jsonable(ref, nonfinite_as_null=True))
    out["Ts"] = sha256_json(float(Ts))
    out["package_version"] = sha256_json(str(version))
    out["verdict"] = sha256_json({"validated": bool(validated)})
    return out


def make_seal(controller: str, gains, params: PlantParams, structure: dict, acceptance,
              reference_gains, Ts: float, validated: bool, version: str = __version__) -> dict:
    """The seal the gate writes (``validation.seal`` of a gains file)."""
    comp = components(controller, gains, params, structure, acceptance, reference_gains, Ts,
                      version, validated)
    ref = reference_gains if isinstance(reference_gains, dict) or reference_gains is None \
        else gain_values(reference_gains)
    return {"format": SEAL_FORMAT, "version": SEAL_VERSION, "sha256": sha256_json(comp),
            "components": comp,
            # what an export cannot read elsewhere, recorded so that it can recompute them
            "judged": {"Ts": float(Ts), "package_version": str(version),
                       "plant_structure": dict(structure),
                       "reference_gains": to_jsonable(ref, nonfinite_as_null=True)}}


def check_seal(doc: dict, path, controller: str, gains, params: PlantParams,
               structure: dict, Ts: float) -> list:
    """What changed since the gate judged the gains file ``doc``: a list of component names
    (empty when the seal matches), or ``["no seal"]`` when the file carries none. ``gains``,
    ``params``, ``structure`` and ``Ts`` are what the export is about to write; the acceptance
    spec and the verdict are read from the file itself. A malformed seal is an
    :class:`InputError` naming the field."""
    val = doc.get("validation")
    seal = val.get("seal") if isinstance(val, dict) else None
    if seal is None:
        return ["no seal"]
    where = "validation.seal"
    if not isinstance(seal, dict) or seal.get("format") != SEAL_FORMAT:
        raise InputError(f"expected a seal of format {SEAL_FORMAT!r}", path, where)
    if not isinstance(seal.get("version"), int) or isinstance(seal.get("version"), bool) \
            or seal["version"] > SEAL_VERSION:
        raise InputError(f"seal version {seal.get('version')!r} is not known to this package "
                         f"(it reads version {SEAL_VERSION}); upgrade hydroarc_jax",
                         path, f"{where}.version")
    recorded, judged = seal.get("components"), seal.get("judged")
    if not isinstance(recorded, dict) or not isinstance(judged, dict):
        raise InputError("expected 'components' and 'judged' objects", path, where)
    acc = val.get("acceptance")
    spec = acc.get("spec") if isinstance(acc, dict) else None
    now = components(controller, gains, params, structure, spec,
                     judged.get("reference_gains"), Ts, judged.get("package_version"),
                     doc.get("validated") is True)
    changed = sorted(k for k in set(now) | set(recorded) if now.get(k) != recorded.get(k))
    if not changed and seal.get("sha256") != sha256_json(recorded):
        changed = ["seal.sha256"]
    if judged.get("package_version") != __version__ and "package_version" not in changed:
        changed.append("package_version")
    return changed


def describe_changes(changed: list, doc: dict) -> str:
    """One sentence naming what changed since the verdict (for the refusal)."""
    if changed == ["no seal"]:
        return ("it carries no validation seal ('validated' without the gate's fingerprint "
                "of what it judged, e.g. set by hand or written by an older release)")
    judged = ((doc.get("validation") or {}).get("seal") or {}).get("judged") or {}
    words = []
    for c in changed:
        if c == "Ts":
            words.append(f"Ts changed (judged at {judged.get('Ts')!r} s)")
        elif c == "package_version":
            words.append(f"the package changed (judged by hydroarc_jax "
                         f"{judged.get('package_version')!r}, this is {__version__!r})")
        elif c == "verdict":
            words.append("the 'validated' flag changed (it is not the gate's verdict)")
        elif c == "plant.structure":
            words.append(f"the plant structure changed (judged with "
                         f"{judged.get('plant_structure')!r})")
        else:
            words.append(f"{c} changed")
    shown = "; ".join(words[:6]) + (f"; ... ({len(words)} in all)" if len(words) > 6 else "")
    return f"what it judged changed since the gate's verdict: {shown}"
