"""Run a generated IEC 61131-3 function block through blark's parse tree (tests only).

:func:`load_function_block` parses the Structured Text with blark (a third-party IEC 61131-3
parser) and translates the parse tree, not the text, into one Python function per call of
the function block: every expression, statement and declaration that executes comes from
blark's tree. Python floats are IEEE doubles, as LREAL.

blark's Earley parser needs seconds per hundred statements, and a generated law has
thousands, made of a few dozen forms (``t5 := t3 * t4;``). So the one-line assignments are
parsed once per *shape*: the line with its variables renamed ``_p0, _p1, ...`` and its
literals ``LREAL#1.0, LREAL#2.0, ...`` (sign kept) in order; the tree of the shape, with the
line's own names and literals put back in the same order, is the tree of the line (a
context-free parse depends on the token kinds only). Each literal spelling form
(``LREAL#9.9E-9``) is parsed too, once, and runs of plain ``name : LREAL;`` temporaries are
parsed through their first line. The rest (declarations, IF/ELSIF structure) is parsed as
one source file.
"""

from __future__ import annotations

import math
import re

import blark.parse as bp
from blark import transform as tf

_KEYWORDS = {"IF", "THEN", "ELSIF", "ELSE", "END_IF", "NOT", "AND", "OR", "XOR", "TRUE",
             "FALSE", "SQRT", "EXP", "LN", "ABS", "MAX", "MIN", "SEL", "EXPT", "SIN", "COS",
             "TAN", "ASIN", "ACOS", "ATAN", "LREAL", "WORD", "BOOL", "MOD"}
_TOKEN = re.compile(r"LREAL#-?\d+\.\d+(?:E[+-]\d+)?|WORD#16#[0-9A-Fa-f]+|\d+|[A-Za-z_]\w*"
                    r"|:=|<=|>=|<>|\S")
_SIMPLE = re.compile(r"^(\s*)[A-Za-z_]\w*(\[\d+\])? := [^;]*;\s*(\(\*.*?\*\))?\s*$")
_TEMP_DECL = re.compile(r"^\s+[A-Za-z_]\w* : (LREAL|BOOL);\s*(\(\*.*?\*\))?\s*$")
_COMMENT = re.compile(r"\(\*.*?\*\)", re.S)
_CONST = re.compile(r"^\s+([A-Za-z_]\w*) : (LREAL|WORD) := (LREAL#-?\d+\.\d+(?:E[+-]\d+)?"
                    r"|WORD#16#[0-9A-Fa-f]+);\s*(\(\*.*?\*\))?\s*$")

_PARSER = None


def _parser():
    global _PARSER
    if _PARSER is None:
        _PARSER = bp.new_parser()
    return _PARSER


def _parse(text: str, start: str):
    res = bp.parse_source_code(text, parser=_parser(), starting_rule=start)
    if res.exception is not None:
        raise res.exception
    return res.transform()


def _shape(line: str):
    """(shape text, names, literals) of a one-line assignment."""
    code = _COMMENT.sub("", line).strip()
    names, lits, out = [], [], []
    for tok in _TOKEN.findall(code):
        if tok.startswith("LREAL#"):
            lits.append(tok)
            out.append(f"LREAL#{'-' if tok[6] == '-' else ''}{len(lits)}.0")
        elif re.fullmatch(r"[A-Za-z_]\w*", tok) and tok.upper() not in _KEYWORDS:
            names.append(tok)
            out.append(f"_p{len(names) - 1}")
        else:
            out.append(tok)
    return " ".join(out), names, lits


def _split(text: str):
    """The skeleton (runs of one-line assignments replaced by one marker statement each,
    runs of plain temporaries and of literal constants by their first line), the runs, and
    the constants left out of the skeleton: {name: literal}."""
    lines = text.split("\n")
    body_at = max(i for i, ln in enumerate(lines) if ln.strip() == "END_VAR") + 1
    out, runs, k = [], [], 0
    in_temp, in_const, consts = False, False, {}
    while k < len(lines):
        ln = lines[k]
        if k < body_at:
            if ln.strip() == "VAR_TEMP":
                in_temp = True
            elif ln.strip() == "VAR CONSTANT":
                in_const = True
            elif ln.strip() == "END_VAR":
                in_temp = in_const = False
            if in_const and _CONST.match(ln):
                out.append(ln)
                while k + 1 < len(lines) and _CONST.match(lines[k + 1]):
                    m = _CONST.match(lines[k + 1])
                    consts[m.group(1)] = m.group(3)  # the same form as the line kept
                    k += 1
                k += 1
                continue
            if in_temp and _TEMP_DECL.match(ln):
                out.append(ln)
                while k + 1 < len(lines) and _TEMP_DECL.match(lines[k + 1]):
                    k += 1  # same form as the line kept
                k += 1
                continue
            out.append(ln)
            k += 1
            continue
        m = _SIMPLE.match(ln)
        if m:
            run = []
            while k < len(lines) and _SIMPLE.match(lines[k]):
                run.append(lines[k])
                k += 1
            out.append(f"{m.group(1)}_run{len(runs)} := _run{len(runs)};")
            runs.append(run)
            continue
        out.append(ln)
        k += 1
    return "\n".join(out), runs, consts


class _Py:
    """blark dataclasses -> Python source."""

    FUNCS = {"ABS": "abs", "SQRT": "_sqrt", "EXP": "_exp", "LN": "_ln", "MAX": "_max",
             "MIN": "_min", "EXPT": "_pow", "SIN": "math.sin", "COS": "math.cos",
             "TAN": "math.tan", "ASIN": "math.asin", "ACOS": "math.acos",
             "ATAN": "math.atan"}

    def __init__(self, names=None, lits=None):
        self.names, self.lits = names, lits

    def name(self, tok) -> str:
        s = str(tok)
        if self.names is not None and re.fullmatch(r"_p\d+", s):
            s = self.names[int(s[2:])]
        return "v_" + s.lower()

    def expr(self, e) -> str:
        if isinstance(e, tf.BinaryOperation):
            op = str(e.op).upper()
            py = {"=": "==", "<>": "!=", "AND": "&", "OR": "|", "XOR": "^"}.get(op, op)
            if op == "/":
                return f"_div({self.expr(e.left)}, {self.expr(e.right)})"
            return f"({self.expr(e.left)} {py} {self.expr(e.right)})"
        if isinstance(e, tf.UnaryOperation):
            op = str(e.op).upper()
            return f"(not {self.expr(e.expr)})" if op == "NOT" else f"({op}{self.expr(e.expr)})"
        if isinstance(e, tf.ParenthesizedExpression):
            return f"({self.expr(e.expr)})"
        if isinstance(e, tf.FunctionCall):
            fn = str(e.name.name).upper()
            args = [self.expr(p.value) for p in e.parameters]
            if fn == "SEL":
                return f"({args[2]} if {args[0]} else {args[1]})"
            return f"{self.FUNCS[fn]}({', '.join(args)})"
        if isinstance(e, tf.Real):
            v = str(e.value)
            if self.lits is not None and re.fullmatch(r"-?\d+\.0", v):
                lit = self.lits[abs(int(float(v))) - 1]
                assert (lit[6] == "-") == v.startswith("-")
                v = lit.split("#", 1)[1]
            return repr(float(v))
        if isinstance(e, tf.Integer):
            return str(int(str(e.value)))
        if isinstance(e, tf.HexBitString):
            return str(int(str(e.value), 16))
        if isinstance(e, tf.Boolean):
            return "True" if str(e.value).upper() == "TRUE" else "False"
        if isinstance(e, tf.SimpleVariable):
            return self.name(e.name)
        if isinstance(e, tf.MultiElementVariable):
            (sub,) = e.elements
            (idx,) = sub.subscripts
            return f"{self.name(e.name.name)}[{self.expr(idx)}]"
        raise NotImplementedError(f"{type(e).__name__} in the ST subset")

    def target(self, v) -> str:
        return self.expr(v)


class FunctionBlock:
    """One instance of the parsed function block; ``call(**inputs)`` runs one cycle and
    returns the outputs (a dict); ``state`` holds the instance's variables."""

    def __init__(self, text: str):
        skeleton, runs, lit_consts = _split(text)
        src = _parse(skeleton, "iec_source")
        (fb,) = src.items
        # the one-line assignments: one parse per shape, all shapes in one statement list
        shapes, lines_shape = {}, []
        forms = {}
        for run in runs:
            for ln in run:
                sh, names, lits = _shape(ln)
                shapes.setdefault(sh, len(shapes))
                lines_shape.append((sh, names, lits))
                for lit in lits:
                    forms.setdefault(re.sub(r"\d+", "9", lit), lit)
        for lit in lit_consts.values():
            forms.setdefault(re.sub(r"\d+", "9", lit), lit)
        order = sorted(shapes, key=shapes.get)
        parsed = _parse("\n".join(order) + "\n" + "\n".join(
            f"_f{i} := {lit};" for i, lit in enumerate(forms.values())), "statement_list")
        stmts = parsed.items[0].statements if hasattr(parsed, "items") else parsed.statements
        assert len(stmts) == len(order) + len(forms)
        for st, lit in zip(stmts[len(order):], forms.values()):
            if lit.startswith("WORD#"):
                assert int(str(st.expression.value), 16) == int(lit.rsplit("#", 1)[1], 16)
            else:
                assert isinstance(st.expression, tf.Real) and float(str(
                    st.expression.value)) == float(lit.split("#", 1)[1])
        tree_of = dict(zip(order, stmts[:len(order)]))
        self.n_shapes, self.n_lines = len(order), len(lines_shape)
        run_code, it = [], iter(lines_shape)
        for run in runs:
            code = []
            for _ in run:
                sh, names, lits = next(it)
                st = tree_of[sh]
                py = _Py(names, lits)
                (var,) = st.variables
                code.append(f"{py.target(var)} = {py.expr(st.expression)}")
            run_code.append(code)

        self.inputs, self.outputs, self.vars, self.consts, self.temps = [], [], {}, {}, {}
        py = _Py()
        for decl in fb.declarations:
            kind = type(decl).__name__
            for item in decl.items:
                (dv,) = item.variables
                name = str(dv.variable.name)
                init = item.init
                if isinstance(init, tf.ArrayTypeInitialization):
                    (sr,) = init.spec.subranges
                    assert int(str(sr.start.value)) == 0
                    val = [0.0] * (int(str(sr.stop.value)) + 1)
                else:
                    typ = str(init.spec.type).upper()
                    val = {"LREAL": 0.0, "BOOL": False, "WORD": 0}[typ]
                    if getattr(init, "value", None) is not None:
                        val = eval(py.expr(init.value), {"math": math})
                if kind == "TemporaryVariableDeclarations":
                    self.temps[name] = val  # initialised at every call, as IEC 61131-3 says
                elif kind == "InputDeclarations":
                    self.inputs.append(name)
                elif kind == "OutputDeclarations":
                    self.outputs.append(name)
                    self.vars[name] = val
                elif kind == "VariableDeclarations" and decl.attrs is not None and \
                        "constant" in str(decl.attrs).lower():
                    self.consts[name] = val
                elif kind == "VariableDeclarations":
                    self.vars[name] = val
        for name, lit in lit_consts.items():
            self.consts[name] = (int(lit.rsplit("#", 1)[1], 16) if lit.startswith("WORD#")
                                 else float(lit.split("#", 1)[1]))
        body = self._statements(fb.body, run_code, 1)
        persistent = list(self.vars)
        head = ["def call(S, " + ", ".join(f"v_{n.lower()}" for n in self.inputs) + "):"]
        head += [f"    v_{n.lower()} = S[{n!r}]" for n in persistent]
        head += [f"    v_{n.lower()} = {v!r}" for n, v in self.temps.items()]
        tail = [f"    S[{n!r}] = v_{n.lower()}" for n in persistent]
        tail.append("    return {" + ", ".join(f"{n!r}: v_{n.lower()}" for n in self.outputs)
                    + "}")
        self.python = "\n".join(head + body + tail) + "\n"
        env = {"math": math, "_sqrt": _sqrt, "_exp": _exp, "_ln": _ln, "_max": max,
               "_min": min, "_pow": _pow, "_div": _div}
        env.update({f"v_{k.lower()}": v for k, v in self.consts.items()})
        exec(compile(self.python, "<st function block>", "exec"), env)
        self._call = env["call"]
        self.state = {k: (list(v) if isinstance(v, list) else v) for k, v in self.vars.items()}

    def _statements(self, sl, runs, depth) -> list:
        pad = "    " * depth
        out = []
        for st in sl.statements:
            if isinstance(st, tf.AssignmentStatement):
                (var,) = st.variables
                name = str(getattr(var, "name", ""))
                m = re.fullmatch(r"_run(\d+)", name)
                if m:
                    out += [pad + ln for ln in runs[int(m.group(1))]]
                    continue
                out.append(f"{pad}{_Py().target(var)} = {_Py().expr(st.expression)}")
            elif isinstance(st, tf.IfStatement):
                out.append(f"{pad}if {_Py().expr(st.if_expression)}:")
                out += self._statements(st.statements, runs, depth + 1) or [pad + "    pass"]
                for ei in st.else_ifs or []:
                    out.append(f"{pad}elif {_Py().expr(ei.if_expression)}:")
                    out += self._statements(ei.statements, runs, depth + 1) or [pad + "    pass"]
                if st.else_clause is not None:
                    out.append(f"{pad}else:")
                    out += self._statements(st.else_clause.statements, runs, depth + 1) or [
                        pad + "    pass"]
            else:
                raise NotImplementedError(f"{type(st).__name__} in the ST subset")
        return out

    def call(self, **inputs) -> dict:
        return self._call(self.state, *(inputs[n] for n in self.inputs))


def load_function_block(text: str) -> FunctionBlock:
    return FunctionBlock(text)


def _sqrt(x):
    return math.sqrt(x) if x >= 0 else (x if x != x else math.nan)


def _exp(x):
    try:
        return math.exp(x)
    except OverflowError:
        return math.inf


def _ln(x):
    if x > 0:
        return math.log(x)
    return -math.inf if x == 0 else math.nan


def _pow(a, b):
    try:
        return a ** b
    except (OverflowError, ZeroDivisionError):
        return math.inf


def _div(a, b):
    try:
        return a / b
    except ZeroDivisionError:
        if a != a or a == 0:
            return math.nan
        return math.copysign(math.inf, a) * math.copysign(1.0, b)
