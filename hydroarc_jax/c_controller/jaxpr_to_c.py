"""Translate a traced JAX function (its jaxpr) into straight-line C99.

This is how the exported controller gets its law: ``jax.make_jaxpr`` of the controller's
own ``init``/``reference_init``/``step`` (the very functions the closed loop runs) gives
the primitive operations, the forward-mode derivatives already expanded by ``jax.jvp``
into ordinary primitives; this module writes one C statement per scalar operation, in
JAX's order, with every constant as an exact hexadecimal literal. Nothing is derived by
hand, and the C computes the same operation sequence as the JAX controller.

Scope: the primitives that scalar control laws made of ``jax.numpy`` elementwise
arithmetic, ``where``/``clip``, small stacks and slices, and nested ``jit``/``custom_jvp``
calls produce, and indexed updates ``x.at[i].set/add`` at constant indices.

**Constants are folded.** An operation whose inputs are all constants (literals, the closed
jaxpr's constants, or results of such operations) is evaluated at export time by JAX itself
(``primitive.bind``, the same primitive the closed loop runs) and enters the C as a
literal; this is what XLA does with the same program. It is how a law may compute from its
gains with any primitive (the valve-aware ARC discretises its reference filter, a matrix
exponential with loops and integer arithmetic, from the gain ``wf``): only the operations
that depend on the controller's inputs need a C translation. Anything else (loops, gathers, random numbers, integer arithmetic) raises
:class:`UnsupportedPrimitive` at export time, naming the primitive and the source line, so a
user geometry that cannot be exported fails loudly instead of producing wrong C.

**Two back ends, one translation.** The interpreter below walks the jaxpr once per
output language; what differs is only how an operation is spelled (:class:`Dialect`):
:data:`C` writes C99 (the exported ``hydroarc_controller.c``), :data:`ST` writes IEC
61131-3 Structured Text (LREAL, the standard functions SQRT, EXP, LN, ABS, SEL), so
the C and the PLC function block execute the same statements in the same order with the
same constants (ST literals as the shortest decimal that reads back to the same float64).

The emitted C uses three macros the including C file defines: ``HR_C(lit)`` for a
floating literal of the working type, ``HR_REAL`` for that type, and ``HR_<FN>`` for the
math functions (``HR_SQRT``, ``HR_EXP``, ...), so the same statements compile in double and
in single precision.
"""

from __future__ import annotations

import math
import os
import re
from dataclasses import dataclass, field

import numpy as np

from jax.extend import core as jcore


class UnsupportedPrimitive(NotImplementedError):
    """A jaxpr operation this translator cannot express in C."""


def real_literal(x: float) -> str:
    """An exact C literal of the working type for the float64 value ``x``."""
    x = float(x)
    if math.isnan(x):
        return "HR_NAN"
    if math.isinf(x):
        return "HR_INF" if x > 0 else "(-HR_INF)"
    if math.copysign(1.0, x) < 0:
        return f"(-HR_C({(-x).hex()}))"
    return f"HR_C({x.hex()})"


@dataclass
class _Val:
    elems: np.ndarray  # object array of C expressions, the value's shape
    kind: str  # "real" or "bool"


@dataclass
class _Const:
    """A value known at export time (numpy array of its own dtype, any dtype)."""

    value: np.ndarray


@dataclass
class _Stmt:
    name: str
    kind: str
    expr: str
    comment: str
    deps: tuple = ()



_UNARY = {
    "neg": "-({0})",
    "sqrt": "HR_SQRT({0})",
    "rsqrt": "HR_C(0x1.0p+0) / HR_SQRT({0})",
    "exp": "HR_EXP({0})",
    "log": "HR_LOG({0})",
    "log1p": "HR_LOG1P({0})",
    "expm1": "HR_EXPM1({0})",
    "sin": "HR_SIN({0})",
    "cos": "HR_COS({0})",
    "tan": "HR_TAN({0})",
    "asin": "HR_ASIN({0})",
    "acos": "HR_ACOS({0})",
    "atan": "HR_ATAN({0})",
    "sinh": "HR_SINH({0})",
    "cosh": "HR_COSH({0})",
    "tanh": "HR_TANH({0})",
    "abs": "HR_FABS({0})",
    "floor": "HR_FLOOR({0})",
    "ceil": "HR_CEIL({0})",
    "square": "({0}) * ({0})",
    "sign": "hr_sign({0})",
    "cbrt": "HR_CBRT({0})",
    "not": "!({0})",
}
_BINARY = {
    "add": "{0} + {1}",
    "add_any": "{0} + {1}",
    "sub": "{0} - {1}",
    "mul": "{0} * {1}",
    "div": "{0} / {1}",
    "max": "hr_max({0}, {1})",
    "min": "hr_min({0}, {1})",
    "pow": "HR_POW({0}, {1})",
    "atan2": "HR_ATAN2({0}, {1})",
    "rem": "HR_FMOD({0}, {1})",
    "nextafter": "HR_NEXTAFTER({0}, {1})",
    "eq": "{0} == {1}",
    "ne": "{0} != {1}",
    "lt": "{0} < {1}",
    "le": "{0} <= {1}",
    "gt": "{0} > {1}",
    "ge": "{0} >= {1}",
    "and": "{0} && {1}",
    "or": "{0} || {1}",
}
_BOOL_RESULT = {"eq", "ne", "lt", "le", "gt", "ge", "and", "or", "not"}
_CALLS = {"jit", "pjit", "closed_call", "core_call", "remat", "checkpoint", "custom_jvp_call",
          "custom_vjp_call", "custom_vjp_call_jaxpr", "custom_lin"}


def st_literal(x: float) -> str:
    """An IEC 61131-3 LREAL literal that reads back to the float64 ``x`` exactly: Python's
    shortest round-trip decimal, spelled with a digit on both sides of the point and an
    upper-case exponent (``1e-05`` -> ``LREAL#1.0E-05``)."""
    x = float(x)
    if not math.isfinite(x):
        raise UnsupportedPrimitive(f"Structured Text has no literal for {x!r}")
    r = repr(abs(x))
    mant, _, exp = r.partition("e")
    if "." not in mant:
        mant += ".0"
    text = mant + (f"E{exp}" if exp else "")
    return f"LREAL#-{text}" if math.copysign(1.0, x) < 0 else f"LREAL#{text}"


@dataclass(frozen=True)
class Dialect:
    """How one output language spells the operations of a translated jaxpr."""

    name: str
    literal: object  # float -> text
    true: str
    false: str
    unary: dict
    binary: dict
    select: str  # {p} predicate, {t} value when true, {f} value when false
    bool_to_real: str
    real_to_bool: str
    max2: str
    min2: str
    unsupported: frozenset = frozenset()

    def one(self) -> str:
        return self.literal(1.0)


C = Dialect("C", real_literal, "1", "0", _UNARY, _BINARY, "({p}) ? {t} : {f}",
            "({0}) ? HR_C(0x1.0p+0) : HR_C(0x0.0p+0)", "({0}) != 0",
            "hr_max({0}, {1})", "hr_min({0}, {1})")

_ST_UNARY = {
    "neg": "-({0})", "sqrt": "SQRT({0})", "rsqrt": "LREAL#1.0 / SQRT({0})", "exp": "EXP({0})",
    "log": "LN({0})", "sin": "SIN({0})", "cos": "COS({0})", "tan": "TAN({0})",
    "asin": "ASIN({0})", "acos": "ACOS({0})", "atan": "ATAN({0})", "abs": "ABS({0})",
    "square": "({0}) * ({0})", "not": "NOT ({0})",
    # sign with XLA's semantics (0 and -0 map to themselves, NaN to NaN)
    "sign": "SEL({0} > LREAL#0.0, SEL({0} < LREAL#0.0, {0}, LREAL#-1.0), LREAL#1.0)",
}
_ST_BINARY = {
    "add": "{0} + {1}", "add_any": "{0} + {1}", "sub": "{0} - {1}", "mul": "{0} * {1}",
    "div": "{0} / {1}",
    # max/min with XLA's semantics, as the C's hr_max/hr_min: a NaN operand gives NaN (the
    # standard MAX/MIN leave NaN undefined, and a comparison-based one drops it: a NaN
    # command would leave the clip at a rail instead of being caught as non-finite)
    "max": "SEL(({0} <> {0}) OR ({0} > {1}), {1}, {0})",
    "min": "SEL(({0} <> {0}) OR ({0} < {1}), {1}, {0})",
    "pow": "EXPT({0}, {1})", "eq": "{0} = {1}", "ne": "{0} <> {1}", "lt": "{0} < {1}",
    "le": "{0} <= {1}", "gt": "{0} > {1}", "ge": "{0} >= {1}", "and": "({0}) AND ({1})",
    "or": "({0}) OR ({1})",
}
#: IEC 61131-3 has no standard function for these (log1p, expm1, cbrt, atan2, the hyperbolic
#: functions, rounding, nextafter); a law that needs one is refused rather than approximated.
ST = Dialect("Structured Text", st_literal, "TRUE", "FALSE", _ST_UNARY, _ST_BINARY,
             "SEL({p}, {f}, {t})", "SEL({0}, LREAL#0.0, LREAL#1.0)", "({0}) <> LREAL#0.0",
             _ST_BINARY["max"], _ST_BINARY["min"],
             frozenset(set(_UNARY) - set(_ST_UNARY) | set(_BINARY) - set(_ST_BINARY)))


def _kind_of(aval, prim="?") -> str:
    dt = np.dtype(aval.dtype)
    if dt == np.bool_:
        return "bool"
    if np.issubdtype(dt, np.floating):
        return "real"
    raise UnsupportedPrimitive(f"{prim}: values of type {dt} are not supported (float and "
                               f"bool only)")


def _where(eqn) -> str:
    """'file.py:line' of the user code that produced ``eqn`` (best effort, for comments)."""
    try:
        from jax._src import source_info_util as si

        fr = si.user_frame(eqn.source_info.traceback)
        if fr is None:
            return ""
        return f"{os.path.basename(fr.file_name)}:{fr.start_line}"
    except Exception:  # private API: comments only, never fatal
        return ""


@dataclass
class CFunctionBody:
    """Straight-line statements computing a traced function (C or Structured Text)."""

    stmts: list = field(default_factory=list)
    outputs: list = field(default_factory=list)  # per output: object array of expressions
    primitives: set = field(default_factory=set)  # translated
    folded: set = field(default_factory=set)  # evaluated at export time (constant inputs)
    dialect: Dialect = C
    prefix: str = "t"

    def names_in(self, expr: str) -> list:
        return re.findall(rf"\b{self.prefix}\d+\b", expr)

    def live(self) -> list:
        """The statements an output depends on, in order (dead code removed)."""
        live = set()
        for out in self.outputs:
            for e in out.ravel():
                live.update(self.names_in(e))
        keep = []
        for st in reversed(self.stmts):
            if st.name in live:
                keep.append(st)
                live.update(st.deps)
        return keep[::-1]

    def lines(self, indent: str = "    ") -> list:
        """The live statements, one line each: C declarations with initialisers, or ST
        assignments (their variables are in :meth:`declarations`)."""
        lines = []
        for st in self.live():
            if self.dialect is ST:
                c = f"  (* {st.comment} *)" if st.comment else ""
                lines.append(f"{indent}{st.name} := {st.expr};{c}")
            else:
                ctype = "HR_REAL" if st.kind == "real" else "int"
                c = f"  /* {st.comment} */" if st.comment else ""
                lines.append(f"{indent}const {ctype} {st.name} = {st.expr};{c}")
        return lines

    def declarations(self, indent: str = "    ") -> list:
        """ST: the VAR_TEMP declarations of the live statements' variables."""
        return [f"{indent}{st.name} : {'LREAL' if st.kind == 'real' else 'BOOL'};"
                for st in self.live()]

    def is_name(self, expr: str) -> bool:
        return bool(re.fullmatch(rf"{self.prefix}\d+", expr))


class _Translator:
    def __init__(self, dialect: Dialect = C, prefix: str = "t"):
        self.d = dialect
        self.body = CFunctionBody(dialect=dialect, prefix=prefix)
        self.n = 0
        self.call_site = ""

    # -- statements -------------------------------------------------------------------
    def emit(self, kind: str, expr: str, comment: str) -> str:
        name = f"{self.body.prefix}{self.n}"
        self.n += 1
        self.body.stmts.append(_Stmt(name, kind, expr, comment,
                                     tuple(self.body.names_in(expr))))
        return name

    # -- values -----------------------------------------------------------------------
    def literal(self, value, aval) -> _Val:
        kind = _kind_of(aval, "literal")
        arr = np.asarray(value)
        out = np.empty(arr.shape, dtype=object)
        for idx in np.ndindex(arr.shape):
            v = arr[idx]
            out[idx] = (self.d.true if bool(v) else self.d.false) if kind == "bool" \
                else self.d.literal(v)
        return _Val(out, kind)

    def read(self, env, atom):
        if isinstance(atom, jcore.Literal):
            return _Const(np.asarray(atom.val, dtype=atom.aval.dtype))
        return env[atom]

    def as_val(self, x, prim="?") -> _Val:
        """A value as C expressions: a constant becomes literals (float and bool only)."""
        if isinstance(x, _Const):
            try:
                return self.literal(x.value, x.value)
            except UnsupportedPrimitive:
                raise UnsupportedPrimitive(
                    f"{prim}: an input of type {x.value.dtype} that is not known at export "
                    "time (float and bool only)") from None
        return x

    # -- the interpreter ----------------------------------------------------------------
    def run(self, jaxpr, consts, args) -> list:
        env = {}
        for v, c in zip(jaxpr.constvars, consts):
            env[v] = _Const(np.asarray(c))
        for v, a in zip(jaxpr.invars, args):
            env[v] = a
        for eqn in jaxpr.eqns:
            ins = [self.read(env, a) for a in eqn.invars]
            outs = self.eqn(eqn, ins)
            for v, o in zip(eqn.outvars, outs):
                if not isinstance(v, jcore.DropVar):
                    env[v] = o
        return [self.read(env, a) for a in jaxpr.outvars]

    def fold(self, eqn, ins) -> list:
        """Evaluate ``eqn`` on constant inputs with JAX (export time)."""
        params = eqn.primitive.get_bind_params(eqn.params)
        with eqn.ctx.manager:
            outs = eqn.primitive.bind(*[i.value for i in ins], **params)
        if not eqn.primitive.multiple_results:
            outs = [outs]
        return [_Const(np.asarray(o)) for o in outs]

    def eqn(self, eqn, ins) -> list:
        prim = eqn.primitive.name
        where = _where(eqn) or self.call_site  # inside jnp's own jits: the caller's line
        p = eqn.params
        out_avals = [v.aval for v in eqn.outvars]

        if all(isinstance(i, _Const) for i in ins) and not eqn.effects:
            self.body.folded.add(prim)
            return self.fold(eqn, ins)
        self.body.primitives.add(prim)
        if prim in ("scatter", "scatter-add", "dynamic_slice", "dynamic_update_slice",
                    "gather"):
            return self._indexed(prim, eqn, ins, where)
        if prim not in _CALLS:
            ins = [self.as_val(i, prim) for i in ins]

        if prim in _CALLS:
            sub = p.get("jaxpr", p.get("call_jaxpr", p.get("fun_jaxpr")))
            if sub is None:
                raise UnsupportedPrimitive(f"{prim} without a jaxpr ({where})")
            outer, self.call_site = self.call_site, where
            try:
                if isinstance(sub, jcore.ClosedJaxpr):
                    return self.run(sub.jaxpr, sub.consts, ins)
                return self.run(sub, (), ins)
            finally:
                self.call_site = outer

        if prim in self.d.unsupported:
            raise UnsupportedPrimitive(f"the primitive {prim!r} ({where or 'unknown line'}) "
                                       f"has no {self.d.name} translation")
        if prim in _UNARY or prim in _BINARY:
            kind = "bool" if prim in _BOOL_RESULT else _kind_of(out_avals[0], prim)
            if prim in ("and", "or", "not") and any(i.kind != "bool" for i in ins):
                raise UnsupportedPrimitive(f"bitwise {prim} on non-boolean values ({where})")
            tmpl = self.d.unary.get(prim) or self.d.binary[prim]
            arrs = np.broadcast_arrays(*[i.elems for i in ins])
            out = np.empty(arrs[0].shape, dtype=object)
            for idx in np.ndindex(out.shape):
                args = [a[idx] for a in arrs]
                # x * 1 and x / 1 are x exactly in IEEE arithmetic (any precision): the
                # unit tangents of the jvps leave many; dropping them only shortens the C.
                if prim == "mul" and args[0] == self.d.one():
                    out[idx] = args[1]
                elif prim in ("mul", "div") and args[1] == self.d.one():
                    out[idx] = args[0]
                else:
                    out[idx] = self.emit(kind, tmpl.format(*args), where)
            return [_Val(out, kind)]

        if prim == "integer_pow":
            return [self._elementwise(ins[0], lambda e: self._ipow(e, int(p["y"]), where),
                                      "real")]
        if prim == "select_n":
            pred, cases = ins[0], ins[1:]
            kind = _kind_of(out_avals[0], prim)
            arrs = np.broadcast_arrays(pred.elems, *[c.elems for c in cases])
            out = np.empty(arrs[0].shape, dtype=object)
            for idx in np.ndindex(out.shape):
                if pred.kind == "bool":
                    if len(cases) != 2:
                        raise UnsupportedPrimitive(f"select_n with a boolean and "
                                                   f"{len(cases)} cases ({where})")
                    expr = self.d.select.format(p=arrs[0][idx], t=arrs[2][idx],
                                                f=arrs[1][idx])
                else:
                    raise UnsupportedPrimitive(f"select_n on an integer index ({where})")
                out[idx] = self.emit(kind, expr, where)
            return [_Val(out, kind)]
        if prim == "clamp":
            lo, x, hi = np.broadcast_arrays(*[i.elems for i in ins])
            out = np.empty(x.shape, dtype=object)
            for idx in np.ndindex(out.shape):  # min(max(x, lo), hi), as lax.clamp
                m = self.emit("real", self.d.max2.format(x[idx], lo[idx]), where)
                out[idx] = self.emit("real", self.d.min2.format(m, hi[idx]), where)
            return [_Val(out, "real")]
        if prim == "convert_element_type":
            src, dst = ins[0], _kind_of(out_avals[0], prim)
            if src.kind == dst:
                return [src]
            if src.kind == "bool" and dst == "real":
                return [self._elementwise(src, lambda e: self.emit(
                    "real", self.d.bool_to_real.format(e), where), "real")]
            return [self._elementwise(src, lambda e: self.emit(
                "bool", self.d.real_to_bool.format(e), where), "bool")]
        if prim in ("copy", "copy_p", "optimization_barrier"):
            return list(ins)

        # -- shape operations: no arithmetic, only re-indexing ------------------------
        if prim == "slice":
            strides = p.get("strides") or (1,) * len(p["start_indices"])
            sl = tuple(slice(a, b, s) for a, b, s in
                       zip(p["start_indices"], p["limit_indices"], strides))
            return [_Val(ins[0].elems[sl], ins[0].kind)]
        if prim == "squeeze":
            return [_Val(np.squeeze(ins[0].elems, axis=tuple(p["dimensions"])), ins[0].kind)]
        if prim == "reshape":
            if p.get("dimensions") not in (None, ()):
                raise UnsupportedPrimitive(f"reshape with a transposition ({where})")
            return [_Val(ins[0].elems.reshape(p["new_sizes"]), ins[0].kind)]
        if prim == "expand_dims":
            return [_Val(np.expand_dims(ins[0].elems, tuple(p["dimensions"])), ins[0].kind)]
        if prim == "broadcast_in_dim":
            shape, bdims = tuple(p["shape"]), tuple(p["broadcast_dimensions"])
            src = ins[0].elems
            expanded = [1] * len(shape)
            for i, d in enumerate(bdims):
                expanded[d] = src.shape[i]
            out = np.broadcast_to(src.reshape(expanded), shape).copy()
            return [_Val(out, ins[0].kind)]
        if prim == "concatenate":
            return [_Val(np.concatenate([i.elems for i in ins], axis=p["dimension"]),
                         ins[0].kind)]
        if prim == "stack":
            return [_Val(np.stack([i.elems for i in ins], axis=p["axis"]), ins[0].kind)]
        if prim == "transpose":
            return [_Val(np.transpose(ins[0].elems, p["permutation"]), ins[0].kind)]
        if prim == "rev":
            return [_Val(np.flip(ins[0].elems, axis=tuple(p["dimensions"])), ins[0].kind)]

        # -- small reductions and contractions, summed left to right -------------------
        if prim in ("reduce_sum", "reduce_max", "reduce_min"):
            op = {"reduce_sum": "{0} + {1}", "reduce_max": self.d.max2,
                  "reduce_min": self.d.min2}[prim]
            x = ins[0].elems
            axes = tuple(p["axes"])
            keep = [d for d in range(x.ndim) if d not in axes]
            moved = np.moveaxis(x, axes, tuple(range(x.ndim - len(axes), x.ndim)))
            moved = moved.reshape(moved.shape[:len(keep)] + (-1,))
            out = np.empty(moved.shape[:-1], dtype=object)
            for idx in np.ndindex(out.shape):
                terms = list(moved[idx])
                acc = terms[0]
                for t in terms[1:]:
                    acc = self.emit("real", op.format(acc, t), where)
                out[idx] = acc
            return [_Val(out, "real")]
        if prim == "dot_general":
            (lc, rc), (lb, rb) = p["dimension_numbers"]
            a, b = ins[0].elems, ins[1].elems
            if lb or rb or len(lc) != 1 or len(rc) != 1 or a.ndim > 2 or b.ndim > 2:
                raise UnsupportedPrimitive(f"dot_general beyond matrix-vector ({where})")
            a = np.moveaxis(a, lc[0], -1)
            b = np.moveaxis(b, rc[0], 0)
            out = np.empty(a.shape[:-1] + b.shape[1:], dtype=object)
            for i in np.ndindex(a.shape[:-1]):
                for j in np.ndindex(b.shape[1:]):
                    acc = self.emit("real", f"{a[i + (0,)]} * {b[(0,) + j]}", where)
                    for k in range(1, a.shape[-1]):
                        term = self.emit("real", f"{a[i + (k,)]} * {b[(k,) + j]}", where)
                        acc = self.emit("real", f"{acc} + {term}", where)
                    out[i + j] = acc
            return [_Val(out, "real")]

        raise UnsupportedPrimitive(
            f"the primitive {prim!r} ({where or 'unknown source line'}) has no C translation; "
            f"the exported law may use elementwise jax.numpy arithmetic, where/clip, "
            f"stack/slice and nested jit/custom_jvp only")

    def _indexed(self, prim, eqn, ins, where) -> list:
        """Indexed reads and updates at indices known at export time. JAX applies the
        operation itself to arrays of element numbers (operand element k is k + 1, update
        element k is -(k + 1)), which says where each output element comes from; the C is
        then re-indexing, and for scatter-add one addition per update element (where it
        lands is found by scatter-adding a one-hot update onto zeros)."""
        idx_pos = {"scatter": (1,), "scatter-add": (1,), "gather": (1,),
                   "dynamic_slice": tuple(range(1, len(ins))),
                   "dynamic_update_slice": tuple(range(2, len(ins)))}[prim]
        if any(not isinstance(ins[k], _Const) for k in idx_pos):
            raise UnsupportedPrimitive(f"{prim} at an index computed at run time ({where})")
        data = [k for k in range(len(ins)) if k not in idx_pos]
        vals = {k: self.as_val(ins[k], prim) for k in data}
        kind = _kind_of(eqn.outvars[0].aval, prim)
        dtype = np.dtype(eqn.invars[data[0]].aval.dtype)
        if kind != "real":
            raise UnsupportedPrimitive(f"{prim} on {dtype} values ({where})")
        base = vals[data[0]].elems
        if prim == "scatter-add":
            upd = vals[data[1]].elems
            out = base.copy()
            for j in range(upd.size):
                onehot = np.zeros(upd.size, dtype=dtype)
                onehot[j] = 1.0
                hit = self.fold(eqn, [_Const(np.zeros(base.shape, dtype=dtype)), ins[1],
                                      _Const(onehot.reshape(upd.shape))])[0].value
                for i in zip(*np.nonzero(hit)):
                    out[i] = self.emit(kind, f"{out[i]} + {upd.ravel()[j]}", where)
            return [_Val(out, kind)]
        codes = {data[0]: np.arange(1, base.size + 1, dtype=dtype).reshape(base.shape)}
        srcs = {1: base.ravel()}
        if len(data) > 1:
            upd = vals[data[1]].elems
            codes[data[1]] = -np.arange(1, upd.size + 1, dtype=dtype).reshape(upd.shape)
            srcs[-1] = upd.ravel()
        args = [_Const(codes[k]) if k in codes else ins[k] for k in range(len(ins))]
        mapped = self.fold(eqn, args)[0].value
        out = np.empty(mapped.shape, dtype=object)
        for i in np.ndindex(mapped.shape):
            c = int(mapped[i])
            if c == 0 or float(mapped[i]) != c:
                raise UnsupportedPrimitive(f"{prim}: an output element from no single input "
                                           f"element ({where})")
            out[i] = srcs[1][c - 1] if c > 0 else srcs[-1][-c - 1]
        return [_Val(out, kind)]

    def _elementwise(self, val: _Val, fn, kind: str) -> _Val:
        out = np.empty(val.elems.shape, dtype=object)
        for idx in np.ndindex(out.shape):
            out[idx] = fn(val.elems[idx])
        return _Val(out, kind)

    def _ipow(self, x: str, y: int, where: str) -> str:
        """jax.lax.integer_pow as JAX lowers it: square-and-multiply, then 1/acc if y < 0."""
        if y == 0:
            return self.d.one()
        recip, y = y < 0, abs(y)
        acc = None
        while y > 0:
            if y & 1:
                acc = x if acc is None else self.emit("real", f"{acc} * {x}", where)
            y >>= 1
            if y > 0:
                x = self.emit("real", f"{x} * {x}", where)
        if recip:
            acc = self.emit("real", f"{self.d.one()} / {acc}", where)
        return acc


def translate(closed_jaxpr, inputs, dialect: Dialect = C, prefix: str = "t") -> CFunctionBody:
    """Statements (C, or Structured Text with ``dialect=ST``) for ``closed_jaxpr`` applied
    to ``inputs``; the statements' variables are ``prefix`` + a number.

    ``inputs``: one entry per jaxpr input, a nested list (or string) of C expressions with
    the input's shape, e.g. ``["y[0]", "y[1]", "y[2]", "y[3]"]`` for a (4,) vector.
    Returns the body; ``body.outputs[i]`` is an object array of the C expressions of the
    i-th output (statement names or literals).
    """
    tr = _Translator(dialect, prefix)
    jaxpr = closed_jaxpr.jaxpr
    args = []
    for v, inp in zip(jaxpr.invars, inputs):
        arr = np.empty(v.aval.shape, dtype=object)
        flat = np.array(inp, dtype=object).reshape(v.aval.shape)
        arr[...] = flat
        args.append(_Val(arr, _kind_of(v.aval, "input")))
    outs = tr.run(jaxpr, closed_jaxpr.consts, args)
    tr.body.outputs = [tr.as_val(o, "output").elems for o in outs]
    return tr.body
